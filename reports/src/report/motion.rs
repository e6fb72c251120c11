//! The table's moves checked against the gyros: what the report carries of
//! it ([`MotionCheck`], one [`MotionWindow`] per still window reached) and
//! its short section.
//!
//! The station computes the check (its `motion_check` module); this module
//! only holds and shows it, and must not judge a calibration by it.

use super::doc::{Block, Table};
use serde::{Deserialize, Serialize};

/// The board's fused gyro rate carried the attitude through every move of
/// the run, leg by leg (from the table's attitude at the end of one still
/// window to the next's first frame); each still window's carried attitude
/// against the one the calibration assumed (the table's reported angles).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionCheck {
    /// Chips whose calibrated gyros were fused.
    pub chips: usize,
    /// The first window of each capture session (where the legs start), and
    /// any after the data lost the attitude, by name.
    pub starts: Vec<String>,
    /// Every still window compared, in time order.
    pub windows: Vec<MotionWindow>,
    /// Still windows the propagation did not reach (a clock break, a
    /// window without frames), by name.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unchecked: Vec<String>,
}

/// One still window: the carried attitude less the assumed one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionWindow {
    /// The plan step (0-based) and the window's name.
    pub step: usize,
    pub name: String,
    /// The leg's time: from the end of the still window before, s.
    pub elapsed_s: f64,
    /// The whole disagreement angle, arcsec.
    pub angle_arcsec: f64,
    /// Its part about the vertical (positive: the board's heading is
    /// further clockwise, seen from above, than assumed), arcsec.
    pub heading_arcsec: f64,
    /// Its horizontal part (the up direction's), arcsec.
    pub tilt_arcsec: f64,
    /// What the propagation may be off for a table that moved right
    /// (from the chips' gyro noise, bias and scale uncertainty), arcsec.
    pub threshold_arcsec: f64,
}

impl MotionWindow {
    /// Past its threshold: the table did not move as commanded.
    pub fn flagged(&self) -> bool {
        self.angle_arcsec > self.threshold_arcsec
    }

    /// The disagreement as a fraction of the threshold.
    pub fn ratio(&self) -> f64 {
        self.angle_arcsec / self.threshold_arcsec.max(f64::MIN_POSITIVE)
    }
}

/// What a run's summary line says of the check (arcsec to 0.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionWorst {
    /// The largest disagreement, arcsec, and where.
    pub angle_arcsec: f64,
    pub threshold_arcsec: f64,
    pub step: usize,
    pub window: String,
    /// Windows past their threshold.
    pub flagged: usize,
    pub windows: usize,
}

impl MotionCheck {
    /// The window with the largest disagreement.
    pub fn largest(&self) -> Option<&MotionWindow> {
        self.windows
            .iter()
            .max_by(|a, b| a.angle_arcsec.total_cmp(&b.angle_arcsec))
    }

    /// Windows past their threshold, in time order.
    pub fn flagged(&self) -> Vec<&MotionWindow> {
        self.windows.iter().filter(|w| w.flagged()).collect()
    }

    pub fn worst(&self) -> Option<MotionWorst> {
        let w = self.largest()?;
        let tenth = |x: f64| (x * 10.0).round() / 10.0;
        Some(MotionWorst {
            angle_arcsec: tenth(w.angle_arcsec),
            threshold_arcsec: tenth(w.threshold_arcsec),
            step: w.step,
            window: w.name.clone(),
            flagged: self.flagged().len(),
            windows: self.windows.len(),
        })
    }

    /// One line for people: the largest disagreement, or the windows where
    /// the table did not move as commanded.
    pub fn summary(&self) -> String {
        let Some(w) = self.largest() else {
            return "no still window after the first: nothing to compare".into();
        };
        let flagged = self.flagged();
        match flagged.first() {
            None => format!(
                "The table moved as commanded: largest disagreement {:.1} arcsec at step {} ('{}'), threshold {:.1} arcsec ({} windows)",
                w.angle_arcsec,
                w.step,
                w.name,
                w.threshold_arcsec,
                self.windows.len()
            ),
            Some(f) => format!(
                "THE TABLE DID NOT MOVE AS COMMANDED: {} of {} windows past the threshold, the first at step {} ('{}'): {:.1} arcsec (heading {:.1}, tilt {:.1}), threshold {:.1} arcsec; check the table's axes and the fixture, the calibration assumed the commanded attitude",
                flagged.len(),
                self.windows.len(),
                f.step,
                f.name,
                f.angle_arcsec,
                f.heading_arcsec,
                f.tilt_arcsec,
                f.threshold_arcsec
            ),
        }
    }
}

/// Rows shown besides the flagged windows: the largest ones.
const SHOWN: usize = 5;

/// The section: the summary, then the flagged windows and the largest
/// others (at most [`SHOWN`] rows beyond the flagged).
pub(crate) fn motion_section(m: &MotionCheck) -> Vec<Block> {
    let mut blocks = vec![
        Block::Heading("The table's moves checked by the gyros".into()),
        Block::Para(format!(
            "The fused gyro rate of {} calibrated chips carried the attitude through every move of the run (the Earth's rate taken out), leg by leg: from the end of one still window, starting at the table's attitude there, to the first frame of the next, where it is compared with the table's (the attitude the calibration assumed). Started at {}. {}.",
            m.chips,
            if m.starts.is_empty() {
                "the first still window".to_string()
            } else {
                m.starts.join(", ")
            },
            m.summary()
        )),
    ];
    let mut rows: Vec<&MotionWindow> = m.flagged();
    let mut rest: Vec<&MotionWindow> = m.windows.iter().filter(|w| !w.flagged()).collect();
    rest.sort_by(|a, b| b.ratio().total_cmp(&a.ratio()));
    rows.extend(rest.into_iter().take(SHOWN));
    if !rows.is_empty() {
        let mut t = Table::new(&[
            "Step",
            "Window",
            "Leg (s)",
            "Angle (arcsec)",
            "Heading (arcsec)",
            "Tilt (arcsec)",
            "Threshold (arcsec)",
            "Check",
        ]);
        for w in rows {
            t.row(vec![
                w.step.to_string(),
                w.name.clone(),
                format!("{:.0}", w.elapsed_s),
                format!("{:.1}", w.angle_arcsec),
                format!("{:+.1}", w.heading_arcsec),
                format!("{:.1}", w.tilt_arcsec),
                format!("{:.1}", w.threshold_arcsec),
                if w.flagged() { "FAIL" } else { "ok" }.into(),
            ]);
        }
        blocks.push(Block::Table(t));
    }
    if !m.unchecked.is_empty() {
        blocks.push(Block::Para(format!(
            "Not reached by the propagation: {}.",
            m.unchecked.join(", ")
        )));
    }
    blocks
}
