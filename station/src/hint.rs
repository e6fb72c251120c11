//! What the operator should do next after a device or executor error. The
//! core's errors say what went wrong; the hints name the station's own
//! files and commands, so they live here.
//!
//! Must not: know a layer above it: the session and the devices both
//! attach these hints.

use procedures::device::DeviceError;
use procedures::exec::ExecError;

/// A hint for the operator, in the station's words.
pub trait Hint {
    fn hint(&self) -> &'static str;
}

impl Hint for DeviceError {
    fn hint(&self) -> &'static str {
        match self {
            DeviceError::NotFound { .. } => {
                "check the cable and the port name in station.toml (ls /dev/serial/by-id)"
            }
            DeviceError::PermissionDenied { .. } => {
                "add your user to the 'dialout' group (sudo usermod -aG dialout $USER) and log in again"
            }
            DeviceError::PortBusy { .. } => {
                "close the other program using the port (fuser -v <port>)"
            }
            DeviceError::Timeout { .. } => {
                "check that the device is powered and the baud rate matches; then retry"
            }
            DeviceError::Refused { .. } => "see the device manual for the error code",
            DeviceError::Fault { .. } => {
                "inspect the table for the fault cause, then clear it (`station resume <run-dir> --clear-faults`) before the next run"
            }
            DeviceError::EStop { .. } => {
                "release the e-stop once the area is safe, then start the run again or resume it"
            }
            DeviceError::WatchdogTrip { .. } => {
                "the station stopped talking to the table; check the link, then resume the run"
            }
            DeviceError::Aborted { .. } => "resume the run when ready",
            DeviceError::LinkLost { .. } => {
                "check the cable and power; then resume the run with `station resume <run-dir>`"
            }
            DeviceError::Protocol { .. } => {
                "check that the device speaks the protocol version this station expects"
            }
            DeviceError::WrongDevice { .. } => {
                "check which device is on which port (ls -l /dev/serial/by-id) and the port names and baud rates in station.toml"
            }
            DeviceError::Io { .. } => "check the cable and the port",
            DeviceError::OperatorAbort => "resume with `station resume <run-dir>` when ready",
            DeviceError::ChamberAlarm { .. } => {
                "find the alarm's cause at the chamber (its manual lists the code), clear it at the panel, then resume the run with `station resume <run-dir>`"
            }
            DeviceError::DoorOpen { .. } => {
                "close the chamber door, then resume the run with `station resume <run-dir>` (the interrupted temperature point is soaked again)"
            }
        }
    }
}

impl Hint for ExecError {
    fn hint(&self) -> &'static str {
        match self {
            ExecError::Device { source, .. } => source.hint(),
            ExecError::Aborted { .. } => "resume with `station resume <run-dir>` when ready",
            ExecError::MoveTimeout { .. } => {
                "check the table for an obstruction or a drive problem, then resume the run"
            }
            ExecError::Quality { .. } => {
                "check the board's cable and mounting (vibration, loose fixture), then resume the run"
            }
            ExecError::Sink { .. } => "check the output directory (disk space, permissions)",
            ExecError::Soak { .. } => {
                "check that the chamber reaches the point (door sealed, capacity) and the boards' mounting, or widen chamber.soak; then resume the run"
            }
            ExecError::Chamber { .. } => {
                "check the chamber at its panel and its link, then resume the run with `station resume <run-dir>`"
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hints_name_what_the_station_has() {
        let wrong = DeviceError::WrongDevice {
            port: "/dev/ttyACM0".into(),
            command: "HELLO 1".into(),
            detail: "A5 5A".into(),
        };
        assert!(wrong.hint().contains("/dev/serial/by-id"));
        let lost = DeviceError::LinkLost {
            port: "p".into(),
            reason: "r".into(),
        };
        let e = ExecError::Device {
            step: "s".into(),
            source: lost,
        };
        assert!(e.hint().contains("station resume"));
        let fault = DeviceError::Fault {
            port: "p".into(),
            axis: 1,
            faults: vec![procedures::device::TableFault::Drive],
            detail: "d".into(),
        };
        assert!(fault.hint().contains("--clear-faults"));
    }
}
