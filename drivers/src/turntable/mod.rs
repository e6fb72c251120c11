//! RTC-3 turntable (in progress).
