"""The vehicle config: TOML, environment overrides, refusals that name the field."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field

from shared.config import ConfigError, Section, load_config

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "wheelchair.toml"


class TerrainSection(Section):
    threads: int = Field(default=2, ge=1)
    backend: str = "rca"


def write(tmp_path, text: str) -> Path:
    p = tmp_path / "vehicle.toml"
    p.write_text(text)
    return p


def test_defaults_follow_the_paper():
    cfg = load_config(env={})
    assert cfg.vehicle_id == "wheelchair"
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.rate_hz) == (1280, 1024, 5.0)
    assert cfg.rates.imu_hz == 200
    assert cfg.zenoh.connect == ["tcp/127.0.0.1:7447"] and not cfg.zenoh.multicast_scouting


def test_shipped_example_config_loads():
    cfg = load_config(EXAMPLE, env={})
    assert cfg.vehicle_id == "wheelchair" and cfg.camera.mount.z == pytest.approx(1.0)


def test_file_then_environment(tmp_path):
    p = write(tmp_path, 'vehicle_id = "chair2"\n[camera]\nfx = 900.0\n[camera.mount]\npitch = 0.2\n'
                        '[terrain]\nthreads = 3\n')
    cfg = load_config(p, env={"RCA_CAMERA_MOUNT_PITCH": "0.25",
                              "RCA_ZENOH_CONNECT": "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447",
                              "RCA_TERRAIN_BACKEND": "semantic"})
    assert cfg.vehicle_id == "chair2" and cfg.camera.fx == 900.0
    assert cfg.camera.mount.pitch == 0.25
    assert cfg.zenoh.connect == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    section = cfg.section("terrain", TerrainSection, env={"RCA_TERRAIN_BACKEND": "semantic"})
    assert section.threads == 3 and section.backend == "semantic"
    assert load_config(env={"RCA_CONFIG": str(p)}).vehicle_id == "chair2"


@pytest.mark.parametrize("text,needle", [
    ("[camera]\nfx = -3.0\n", "camera.fx: Input should be greater than 0"),
    ("[camera.mount]\nz = 0\n", "camera.mount.z"),
    ("[camera]\nwdith = 1280\n", "camera.wdith: Extra inputs are not permitted"),
    ("[camera]\ndistortion = [0.1, 0.2]\n", "camera.distortion"),
    ('vehicle_id = "bad id/with slash"\n', "vehicle_id"),
    ("[zenoh]\nmode = 'router'\n", "zenoh.mode"),
    ("[lidar]\nrate = 3\n", "lidar: unknown section"),
    ("terrain = 3\n", "terrain: must be a table"),
    ("[camera\n", "not valid TOML"),
    # every service section is validated when the config loads, in every command
    ("[terrain]\nthreads = 0\n", "terrain.threads: Input should be greater"),
    ("[planner]\nmax_sped = 0.5\n", "planner.max_sped: Extra inputs are not permitted"),
    ("[estimator]\nwindow = 'big'\n", "estimator.window"),
    ("[recorder]\nqueue_mb = -1\n", "recorder.queue_mb"),
    ("[sim]\nspeed = 2\n", "sim: unknown section"),
])
def test_bad_config_is_refused_with_the_field_path(tmp_path, text, needle):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_config(p, env={})
    assert needle in str(err.value) and str(p) in str(err.value)


def test_bad_environment_value_names_the_variable():
    with pytest.raises(ConfigError, match=r"RCA_CAMERA_FX \(environment\): camera.fx"):
        load_config(env={"RCA_CAMERA_FX": "wide"})


def test_bad_service_section(tmp_path):
    cfg = load_config(env={})
    cfg.sections["terrain"] = {"threads": 0}
    with pytest.raises(ConfigError, match="terrain.threads: Input should be greater"):
        cfg.section("terrain", TerrainSection, env={})
    with pytest.raises(ConfigError, match="RCA_TERRAIN_THREADS"):
        load_config(env={}).section("terrain", TerrainSection, env={"RCA_TERRAIN_THREADS": "x"})


def test_a_section_from_the_environment_is_validated_at_load():
    with pytest.raises(ConfigError, match=r"RCA_PLANNER_MAX_SPEED \(environment\)"):
        load_config(env={"RCA_PLANNER_MAX_SPEED": "fast"})


def test_missing_file():
    with pytest.raises(ConfigError, match="no such config file"):
        load_config("/nonexistent/vehicle.toml", env={})
