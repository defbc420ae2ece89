"""``rca status``'s lines below its table: what each service publishes, and what it refused."""

from services.tools.status import complaints, rates_out
from shared import messages as m


def test_status_names_each_published_rate_and_each_refusal():
    stats = m.Stats(header=m.Header(stamp=5), service="drivers", interval_s=1.0,
                    keys={"sensors/imu": m.KeyStats(msgs_out=200, rate_hz=199.6),
                          "odom": m.KeyStats(msgs_out=50, rate_hz=50.0),
                          "0/imu/data/sensor_msgs::msg::dds_::Imu_/*": m.KeyStats(msgs_in=201),
                          "sensors/points": m.KeyStats(msgs_out=0)},
                    counters={"refused /imu/data": 3, "rate off /imu/data": 1, "tf_links": 4,
                              "refused /points": 0})
    assert rates_out(stats) == "odom 50.0 Hz, sensors/imu 199.6 Hz"
    assert complaints(stats) == "rate off /imu/data 1, refused /imu/data 3"
    assert rates_out(None) == complaints(None) == ""
