//! One simulated board run shared by the tests: a verification drive, the
//! exact calibration (chip 4 dead), the verification and the calibration file.

use crate::synth::Synth;
use procedures::dataset::BoardDataset;
use procedures::device::BoardIdentity;
use procedures::plan::Plan;
use procedures::signal::NoiseDensity;
use procedures::solve::{ChipCalibration, TempRange};
use reports::calfile::{CalibrationFile, CalibrationMeta, CaptureSection, StationSection};
use reports::verify::{BoardVerification, VerifyLimits, verify_board};
use std::sync::OnceLock;

pub const DEAD: usize = 4;

pub struct Fixture {
    pub synth_truth: Vec<procedures::signal::ChipTruth>,
    pub ds: BoardDataset,
    pub cals: Vec<Result<ChipCalibration, String>>,
    pub verification: BoardVerification,
    pub file: CalibrationFile,
}

pub fn identity() -> BoardIdentity {
    BoardIdentity {
        model: "IMUA-16".into(),
        serial: "A16-000123".into(),
        firmware: "2.4.1".into(),
        chips: 16,
        part: "ICM-20602".into(),
    }
}

pub fn meta(time_utc: &str) -> CalibrationMeta {
    CalibrationMeta {
        board: (&identity()).into(),
        station: StationSection {
            id: "cal-station-2".into(),
            software_version: "0.1.0".into(),
            operator: "J. O'Neil <line 3>".into(),
            time_utc: time_utc.into(),
        },
        site: procedures::earth::Site::REFERENCE,
        plan: Plan::quick(),
        capture: CaptureSection {
            file: "capture-board0.bin".into(),
            sha256: reports::calfile::sha256_hex(b"raw capture bytes"),
        },
    }
}

pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let mut s = Synth::new(42, NoiseDensity::ICM20602);
        s.models[DEAD].dead = true;
        let (still, rotations) = s.verify_drive(4.0);
        let ds = s.dataset("A16-000123", still, rotations);
        let mut cals = s.truth_cals();
        // As the solve records it: each chip's temperature over the data.
        for (i, c) in cals.iter_mut().enumerate() {
            if let Ok(c) = c {
                let mean_c = 31.0 + 0.1 * i as f64;
                c.temperature = Some(TempRange {
                    mean_c,
                    min_c: mean_c - 0.4,
                    max_c: mean_c + 0.5,
                });
            }
        }
        cals[DEAD] =
            Err("chip 4 delivered no valid sample (chip_ok clear in every frame)".to_string());
        let verification = verify_board(&ds, &cals, &VerifyLimits::default());
        let file = CalibrationFile::assemble(
            meta("2026-12-13T09:35:53Z"),
            &ds.geometry,
            &cals,
            &verification,
        )
        .expect("assemble");
        Fixture {
            synth_truth: s.models.iter().map(|m| m.truth).collect(),
            ds,
            cals,
            verification,
            file,
        }
    })
}
