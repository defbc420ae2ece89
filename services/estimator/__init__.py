"""The estimator: vehicle state, vibration spectra and live PMI from IMU and odometry."""
