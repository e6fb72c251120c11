//! IMU array link (in progress).
