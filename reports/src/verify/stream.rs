//! The verification as the windows stream ([`VerifyStream`]): each
//! `Purpose::Verify` window is checked the moment it is cut, per chip and
//! for the fused array, with its share of the array noise check, and only
//! those checks are kept (a few numbers a window, never its samples); the
//! board is judged at the end exactly as if every window had been in memory
//! at once, in the run's order whatever order the windows came in.
//!
//! Must not: keep a window's samples, or judge before [`VerifyStream::finish`].

use super::{
    ArrayNoise, BoardVerification, ChipVerification, PoseCheck, RotationCheck, Verdict,
    VerifyLimits, Worst, judge, pose_check, rotation_check, white_noise_per_sample, worst_of,
};
use nalgebra::Vector3;
use procedures::board::BoardGeometry;
use procedures::dataset::{BoardDataset, ChipSeries, RotationWindow, StillWindow};
use procedures::fusion::{Compensator, FusedSeries, fuse_window};
use procedures::solve::ChipCalibration;
use procedures::timeline::Purpose;
use std::fmt::Display;

/// A window's place in the run: (position of its step, index of the window
/// in its step's dataset). Windows are judged in this order.
type Order = (usize, usize);

/// What one window left: per chip (by index) its check, or what the failure
/// says after "chip i: " (`None`: the chip has no compensator); the array's
/// (`None` when no chip has one); for a still window, its share of the
/// noise check (mean single-chip accel and gyro white noise, the fused
/// array's).
struct Checked<C> {
    order: Order,
    chips: Vec<Option<Result<C, String>>>,
    array: Option<Result<C, String>>,
    noise: Option<[f64; 4]>,
}

/// The verification of one board, fed window by window
/// ([`VerifyStream::add`]) and judged by [`VerifyStream::finish`].
pub struct VerifyStream<'g> {
    geometry: &'g BoardGeometry,
    /// Per chip index: its compensator or why it has none.
    cals: Vec<Result<Compensator, String>>,
    compensators: Vec<Option<Compensator>>,
    limits: VerifyLimits,
    still: Vec<Checked<PoseCheck>>,
    rotations: Vec<Checked<RotationCheck>>,
}

/// One window's series, compensated (a chip's) or fused (the array's).
struct Series {
    t_us: Vec<u64>,
    accel: Vec<Vector3<f64>>,
    gyro: Vec<Vector3<f64>>,
}

impl From<ChipSeries> for Series {
    fn from(s: ChipSeries) -> Self {
        Series {
            t_us: s.t_us,
            accel: s.accel_mps2,
            gyro: s.gyro_dps,
        }
    }
}

impl From<FusedSeries> for Series {
    fn from(f: FusedSeries) -> Self {
        Series {
            t_us: f.t_us,
            accel: f.accel_mps2,
            gyro: f.gyro_dps,
        }
    }
}

/// The pose check of one series, or what its failure says.
fn check_still(
    w: &StillWindow,
    chip: Option<usize>,
    s: Option<&Series>,
) -> Result<PoseCheck, String> {
    match s {
        Some(s) if !s.t_us.is_empty() => {
            let f_true = match chip {
                Some(i) => w.f_chip_b_mps2.get(i).copied().unwrap_or(w.f_centre_b_mps2),
                None => w.f_centre_b_mps2,
            };
            Ok(pose_check(
                &w.name,
                &s.accel,
                &s.gyro,
                &f_true,
                &w.omega_b_dps,
            ))
        }
        _ => Err(format!("no valid samples at '{}'", w.name)),
    }
}

/// The rotation check of one series, or what its failure says.
fn check_rotation(w: &RotationWindow, s: Option<&Series>) -> Result<RotationCheck, String> {
    match s {
        Some(s) if !s.t_us.is_empty() => rotation_check(w, &s.t_us, &s.gyro)
            .map_err(|e| format!("the angle on '{}' cannot be checked: {e}", w.name)),
        _ => Err(format!("no valid samples on '{}'", w.name)),
    }
}

impl<'g> VerifyStream<'g> {
    /// A board of `geometry` whose chips (by index) have these compensators
    /// or, for each `Err`, the reason they have none.
    pub fn new(
        geometry: &'g BoardGeometry,
        cals: Vec<Result<Compensator, String>>,
        limits: &VerifyLimits,
    ) -> Self {
        let n = geometry.len().max(cals.len());
        let compensators = (0..n)
            .map(|i| cals.get(i).and_then(|c| c.as_ref().ok().copied()))
            .collect();
        VerifyStream {
            geometry,
            cals,
            compensators,
            limits: *limits,
            still: Vec::new(),
            rotations: Vec::new(),
        }
    }

    /// [`VerifyStream::new`] with each chip's calibration (by index) made
    /// a compensator, or the reason it cannot be: its solve's error, or a
    /// calibration that cannot be inverted.
    pub fn of_calibrations<E: Display>(
        geometry: &'g BoardGeometry,
        cals: &[Result<ChipCalibration, E>],
        limits: &VerifyLimits,
    ) -> Self {
        let comps = cals
            .iter()
            .map(|c| match c {
                Err(e) => Err(format!("calibration failed: {e}")),
                Ok(c) => Compensator::new(c).map_err(|e| format!("calibration unusable: {e}")),
            })
            .collect();
        Self::new(geometry, comps, limits)
    }

    fn used(&self) -> usize {
        self.compensators.iter().filter(|c| c.is_some()).count()
    }

    /// Check every `Purpose::Verify` window of `part` (one step's windows
    /// with their samples, or a whole dataset); `pos` is the step's position
    /// in the run (0 for a whole dataset). Nothing of the samples is kept.
    pub fn add(&mut self, pos: usize, part: &BoardDataset) {
        for (wi, w) in part.still.iter().enumerate() {
            if w.purpose == Purpose::Verify {
                let c = self.still_window((pos, wi), w);
                self.still.push(c);
            }
        }
        for (wi, w) in part.rotations.iter().enumerate() {
            if w.purpose == Purpose::Verify {
                let c = self.rotation_window((pos, wi), w);
                self.rotations.push(c);
            }
        }
    }

    /// Each chip's window compensated (`None` without a compensator or
    /// without the chip in the window) and the fused array's.
    fn series(
        &self,
        chips: &[ChipSeries],
    ) -> (Vec<Option<Option<Series>>>, Option<Option<Series>>) {
        let each = self
            .compensators
            .iter()
            .enumerate()
            .map(|(i, c)| {
                c.as_ref()
                    .map(|c| chips.get(i).map(|s| Series::from(c.series(s))))
            })
            .collect();
        let fused = (self.used() > 0).then(|| {
            fuse_window(chips, self.geometry, &self.compensators)
                .ok()
                .map(Series::from)
        });
        (each, fused)
    }

    fn still_window(&self, order: Order, w: &StillWindow) -> Checked<PoseCheck> {
        let (each, fused) = self.series(&w.chips);
        let chips = each
            .iter()
            .enumerate()
            .map(|(i, s)| s.as_ref().map(|s| check_still(w, Some(i), s.as_ref())))
            .collect();
        let array = fused.as_ref().map(|s| check_still(w, None, s.as_ref()));
        let noise = match &fused {
            Some(Some(f)) if self.used() >= 2 => window_noise(f, &each),
            _ => None,
        };
        Checked {
            order,
            chips,
            array,
            noise,
        }
    }

    fn rotation_window(&self, order: Order, w: &RotationWindow) -> Checked<RotationCheck> {
        let (each, fused) = self.series(&w.chips);
        Checked {
            order,
            chips: each
                .iter()
                .map(|s| s.as_ref().map(|s| check_rotation(w, s.as_ref())))
                .collect(),
            array: fused.as_ref().map(|s| check_rotation(w, s.as_ref())),
            noise: None,
        }
    }

    /// Judge the board on every window added, in the run's order.
    pub fn finish(mut self) -> BoardVerification {
        self.still.sort_by_key(|c| c.order);
        self.rotations.sort_by_key(|c| c.order);
        let mut failures = Vec::new();
        if self.still.is_empty() && self.rotations.is_empty() {
            failures
                .push("board: the dataset has no verification windows (Purpose::Verify)".into());
        }
        let mut chips = Vec::with_capacity(self.compensators.len());
        for i in 0..self.compensators.len() {
            let v = match self.cals.get(i) {
                Some(Ok(_)) => self.verification(Some(i)),
                other => {
                    let reason = match other {
                        Some(Err(e)) => e.clone(),
                        _ => "no calibration".to_string(),
                    };
                    ChipVerification {
                        index: Some(i),
                        calibration_error: Some(reason.clone()),
                        poses: Vec::new(),
                        rotations: Vec::new(),
                        worst: Worst::default(),
                        verdict: Verdict::from_failures(vec![format!("chip {i}: {reason}")]),
                    }
                }
            };
            failures.extend(v.verdict.failures.iter().cloned());
            chips.push(v);
        }
        let used = self.used();
        let array = (used > 0).then(|| self.verification(None));
        match &array {
            Some(a) => failures.extend(a.verdict.failures.iter().cloned()),
            None => failures.push("array: no chip has a usable calibration".to_string()),
        }
        let noise = self.array_noise();
        match &noise {
            Some(nz) => {
                for (what, r) in [("accelerometer", nz.accel_ratio), ("gyro", nz.gyro_ratio)] {
                    if r.is_nan() || r < nz.required_ratio {
                        failures.push(format!(
                            "array: {what} noise ratio {r:.2} is below the limit of {:.2} for {} chips (ideal {:.2})",
                            nz.required_ratio, nz.chips, nz.ideal_ratio
                        ));
                    }
                }
            }
            None if used > 1 => failures
                .push("array: no still verification pose to check the array noise on".into()),
            None => {}
        }
        BoardVerification {
            limits: self.limits,
            chips,
            array,
            noise,
            verdict: Verdict::from_failures(failures),
        }
    }

    /// One chip's (`Some(i)`) or the array's verification from what every
    /// window left of it.
    fn verification(&self, index: Option<usize>) -> ChipVerification {
        let who = match index {
            Some(i) => format!("chip {i}"),
            None => "array".to_string(),
        };
        let mut failures = Vec::new();
        if self.still.is_empty() && self.rotations.is_empty() {
            // Nothing was checked: never report a pass on no evidence.
            failures.push(format!(
                "{who}: not verified (no verification drive in the data)"
            ));
        }
        let poses = kept(&self.still, index, &who, &mut failures);
        let rotations = kept(&self.rotations, index, &who, &mut failures);
        failures.extend(judge(&who, &poses, &rotations, &self.limits));
        ChipVerification {
            index,
            calibration_error: None,
            worst: worst_of(&poses, &rotations),
            poses,
            rotations,
            verdict: Verdict::from_failures(failures),
        }
    }

    /// The array noise check from every still window's share: the mean of
    /// the windows' single-chip and fused white noise.
    fn array_noise(&self) -> Option<ArrayNoise> {
        let used = self.used();
        if used < 2 {
            return None;
        }
        let shares: Vec<[f64; 4]> = self.still.iter().filter_map(|c| c.noise).collect();
        if shares.is_empty() {
            return None;
        }
        let k = shares.len() as f64;
        let mean = |j: usize| shares.iter().map(|s| s[j]).sum::<f64>() / k;
        let (sa, sg, fa, fg) = (mean(0), mean(1), mean(2), mean(3));
        Some(ArrayNoise {
            chips: used,
            single_accel_mps2: sa,
            single_gyro_dps: sg,
            fused_accel_mps2: fa,
            fused_gyro_dps: fg,
            accel_ratio: sa / fa,
            gyro_ratio: sg / fg,
            required_ratio: self.limits.array_noise_ratio_for(used),
            ideal_ratio: (used as f64).sqrt(),
        })
    }
}

/// The checks of one chip (`Some(i)`) or of the array that passed, in
/// window order; each failure, named for `who`, goes to `failures`.
fn kept<C: Clone>(
    windows: &[Checked<C>],
    index: Option<usize>,
    who: &str,
    failures: &mut Vec<String>,
) -> Vec<C> {
    let mut out = Vec::new();
    for c in windows {
        let got = match index {
            Some(i) => c.chips.get(i).and_then(Option::as_ref),
            None => c.array.as_ref(),
        };
        match got {
            Some(Ok(check)) => out.push(check.clone()),
            Some(Err(e)) => failures.push(format!("{who}: {e}")),
            None => {}
        }
    }
    out
}

/// A still window's share of the noise check: the mean white noise of the
/// chips that have some (accel, gyro) and the fused array's; `None` when
/// the fused series or every chip is too short to say.
fn window_noise(fused: &Series, each: &[Option<Option<Series>>]) -> Option<[f64; 4]> {
    let (Some(fa), Some(fg)) = (
        white_noise_per_sample(&fused.accel),
        white_noise_per_sample(&fused.gyro),
    ) else {
        return None;
    };
    let (mut a, mut g, mut n) = (0.0, 0.0, 0usize);
    for s in each.iter().flatten().flatten() {
        if let (Some(x), Some(y)) = (
            white_noise_per_sample(&s.accel),
            white_noise_per_sample(&s.gyro),
        ) {
            a += x;
            g += y;
            n += 1;
        }
    }
    (n > 0).then(|| [a / n as f64, g / n as f64, fa, fg])
}
