//! The plain data the terminal UI shows. The run engine fills these from the
//! configuration, the devices and the solvers; the UI never computes a
//! calibration number itself, it only formats what it is given.
//!
//! Must not: compute anything beyond formatting.

use procedures::device::LinkCounters;

/// Everything the operator must check before the table moves.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SetupView {
    pub operator: String,
    pub station_id: String,
    /// One entry per board: (port, serial, "model / firmware", chip count).
    pub boards: Vec<(String, String, String, usize)>,
    /// The site in one line, e.g. `30.5300 deg N, 0 m, g = 9.793590 m/s^2`.
    pub site: String,
    /// The turntable in one line (identity, axes).
    pub table: String,
    /// How many axes the table has (1..=3): the run screen lists these only.
    /// 0 (unknown) lists all three.
    pub table_axes: usize,
    /// The resolved plan, one line per part (already formatted).
    pub plan_summary: Vec<String>,
    /// Nominal duration of the whole plan, s.
    pub total_duration_s: f64,
    /// Where the run directory is written.
    pub out_dir: String,
    /// Anything the operator should know before confirming.
    pub warnings: Vec<String>,
}

/// Live state of one chip, over the engine's last health window.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChipHealth {
    /// Valid samples per second from this chip, Hz.
    pub frame_rate_hz: f64,
    /// Samples lost since the capture started (frames missing or `chip_ok` clear).
    pub lost: u64,
    /// Samples with any inertial channel at the int16 rails since the capture started.
    pub saturated: u64,
    /// Die temperature, deg C.
    pub temp_c: f64,
    /// The engine's verdict: the chip delivers usable data.
    pub ok: bool,
}

/// Live state of one board (sent by the engine about once a second).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BoardHealth {
    /// Board index, 0-based, in the order of [`SetupView::boards`].
    pub board: usize,
    pub serial: String,
    /// Indexed by chip number (0..16).
    pub chips: Vec<ChipHealth>,
    pub counters: LinkCounters,
}

/// The chamber of a thermal run, as its last soak report said.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChamberView {
    /// The chamber step (the temperature point) the report came from.
    pub step: usize,
    /// The chamber's air (its own sensor) and the set point it controls to
    /// now (in a ramp: where the ramp is), degC.
    pub air_c: f64,
    pub setpoint_c: f64,
    /// The chips' lowest and highest temperature now, degC.
    pub chips_c: Option<(f64, f64)>,
    /// The largest move of any chip over the judged window, degC ...
    pub spread_c: Option<f64>,
    /// ... and how long that window is so far, s.
    pub stable_s: f64,
}

/// When a temperature point counts as soaked (`[chamber.soak]`): every
/// chip within `band_c` degC for `stable_s` seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SoakCriterion {
    pub band_c: f64,
    pub stable_s: f64,
}

/// One chip's calibration result.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChipResultView {
    /// Chip number on the board, 0-based.
    pub index: usize,
    pub pass: bool,
    /// Why the chip failed (the limit it broke), if it did.
    pub reason: Option<String>,
    /// Accelerometer scale-factor error per axis (x, y, z), ppm.
    pub accel_scale_ppm: [f64; 3],
    /// Accelerometer axis misalignment (yz, zx, xy), mrad.
    pub accel_misalign_mrad: [f64; 3],
    /// Gyro scale-factor error per axis (x, y, z), ppm.
    pub gyro_scale_ppm: [f64; 3],
    /// Gyro axis misalignment (yz, zx, xy), mrad.
    pub gyro_misalign_mrad: [f64; 3],
    /// RMS accelerometer residual after calibration, mg.
    pub accel_resid_mg: f64,
    /// RMS gyro residual after calibration, deg/s.
    pub gyro_resid_dps: f64,
}

/// One board's calibration result.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BoardResultView {
    pub serial: String,
    pub pass: bool,
    /// The limits the board failed, one line each.
    pub failures: Vec<String>,
    /// Files written for this board.
    pub files: Vec<String>,
    pub chips: Vec<ChipResultView>,
}

/// The outcome of a finished run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ResultsView {
    pub boards: Vec<BoardResultView>,
    /// Run-level reports (summary, plots).
    pub report_paths: Vec<String>,
}

/// Why the run stopped early.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FailureView {
    /// The error and its causes, outermost first, one per entry.
    pub causes: Vec<String>,
    /// The engine confirmed the table stopped and disarmed afterwards. When
    /// false the UI tells the operator to check the table before approaching.
    pub table_safe: bool,
    /// The run directory to resume from, if one was created.
    pub run_dir: Option<String>,
    /// What the operator should do next, if the engine knows better than
    /// "resume the run".
    pub hint: Option<String>,
}

impl FailureView {
    /// A failure from its causes, outermost first.
    pub fn new(causes: Vec<String>, table_safe: bool) -> Self {
        FailureView {
            causes,
            table_safe,
            run_dir: None,
            hint: None,
        }
    }

    /// A failure from an error and its `source()` chain (an `anyhow::Error`
    /// converts with `err.as_ref()`).
    pub fn from_error(err: &(dyn std::error::Error + 'static), table_safe: bool) -> Self {
        let mut causes = Vec::new();
        let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(err);
        while let Some(e) = cur {
            causes.push(e.to_string());
            cur = e.source();
        }
        Self::new(causes, table_safe)
    }

    pub fn with_run_dir(mut self, run_dir: impl Into<String>) -> Self {
        self.run_dir = Some(run_dir.into());
        self
    }

    pub fn with_hint(mut self, hint: impl Into<String>) -> Self {
        self.hint = Some(hint.into());
        self
    }
}
