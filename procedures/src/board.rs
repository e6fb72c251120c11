//! Board geometry: where each chip sits on the array board and how its axes
//! map to the board frame (as the board reports with `GEOM?`).
//!
//! The board frame has its origin at the board's geometric centre, x and y in
//! the PCB plane as printed, z out of the component side.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A signed board (or chip) axis: `+X`, `-Y`, ...
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct SignedAxis {
    /// 0 = x, 1 = y, 2 = z.
    pub axis: usize,
    pub negative: bool,
}

impl SignedAxis {
    pub const PX: SignedAxis = SignedAxis {
        axis: 0,
        negative: false,
    };
    pub const NX: SignedAxis = SignedAxis {
        axis: 0,
        negative: true,
    };
    pub const PY: SignedAxis = SignedAxis {
        axis: 1,
        negative: false,
    };
    pub const NY: SignedAxis = SignedAxis {
        axis: 1,
        negative: true,
    };
    pub const PZ: SignedAxis = SignedAxis {
        axis: 2,
        negative: false,
    };
    pub const NZ: SignedAxis = SignedAxis {
        axis: 2,
        negative: true,
    };

    /// Unit vector of this axis.
    pub fn vector(self) -> Vector3<f64> {
        let mut v = Vector3::zeros();
        v[self.axis] = if self.negative { -1.0 } else { 1.0 };
        v
    }

    pub fn opposite(self) -> Self {
        SignedAxis {
            axis: self.axis,
            negative: !self.negative,
        }
    }

    /// The axis letter without its sign.
    pub fn letter(self) -> char {
        ['X', 'Y', 'Z'][self.axis]
    }

    /// The signed axis closest to `v` (largest absolute component).
    pub fn nearest(v: &Vector3<f64>) -> Self {
        let axis = v.iamax();
        SignedAxis {
            axis,
            negative: v[axis] < 0.0,
        }
    }
}

impl fmt::Display for SignedAxis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}{}",
            if self.negative { '-' } else { '+' },
            self.letter()
        )
    }
}

impl FromStr for SignedAxis {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim();
        let (neg, rest) = match t.as_bytes().first() {
            Some(b'+') => (false, &t[1..]),
            Some(b'-') => (true, &t[1..]),
            _ => (false, t),
        };
        let axis = match rest {
            "X" | "x" => 0,
            "Y" | "y" => 1,
            "Z" | "z" => 2,
            _ => {
                return Err(format!(
                    "'{s}' is not a board axis (expected one of +X -X +Y -Y +Z -Z)"
                ));
            }
        };
        Ok(SignedAxis {
            axis,
            negative: neg,
        })
    }
}

impl TryFrom<String> for SignedAxis {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<SignedAxis> for String {
    fn from(a: SignedAxis) -> String {
        a.to_string()
    }
}

/// How a chip's axes map to the board: `axes=-Y+X+Z` means chip x = board -y,
/// chip y = board +x, chip z = board +z. Always a proper rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisMap(pub [SignedAxis; 3]);

impl AxisMap {
    pub const IDENTITY: AxisMap = AxisMap([SignedAxis::PX, SignedAxis::PY, SignedAxis::PZ]);

    /// C_b_c: rotates a vector from chip axes into board axes (its columns are
    /// the chip axes expressed in the board frame).
    pub fn chip_to_board(&self) -> Matrix3<f64> {
        Matrix3::from_columns(&[self.0[0].vector(), self.0[1].vector(), self.0[2].vector()])
    }

    /// C_c_b = C_b_c^T.
    pub fn board_to_chip(&self) -> Matrix3<f64> {
        self.chip_to_board().transpose()
    }
}

impl fmt::Display for AxisMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}{}", self.0[0], self.0[1], self.0[2])
    }
}

impl FromStr for AxisMap {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let b = s.as_bytes();
        if b.len() != 6 || !b.iter().step_by(2).all(|c| *c == b'+' || *c == b'-') {
            return Err(format!(
                "'{s}' is not an axis map (expected three signed axes such as -Y+X+Z)"
            ));
        }
        let a: [SignedAxis; 3] = [s[0..2].parse()?, s[2..4].parse()?, s[4..6].parse()?];
        let m = AxisMap(a);
        let det = m.chip_to_board().determinant();
        if (det - 1.0).abs() > 1e-9 {
            return Err(format!(
                "axis map '{s}' is not a proper rotation (determinant {det:+.0}; each of x, y, z must appear once and the frame must be right-handed)"
            ));
        }
        Ok(m)
    }
}

/// One chip's place on the board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipGeometry {
    /// 0-based chip index as the board numbers them.
    pub index: usize,
    /// Centre of the chip's proof masses in the board frame, metres.
    pub pos_m: Vector3<f64>,
    pub axes: AxisMap,
}

/// All chips of a board.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardGeometry {
    pub chips: Vec<ChipGeometry>,
}

impl BoardGeometry {
    /// The reference 16-chip layout: a 4x4 grid, 12 mm pitch, chips alternately
    /// rotated by 90 degrees about z (as routed on the reference PCB).
    pub fn reference16() -> Self {
        let rot90 = AxisMap([SignedAxis::PY, SignedAxis::NX, SignedAxis::PZ]);
        let chips = (0..16)
            .map(|i| {
                let row = (i / 4) as f64;
                let col = (i % 4) as f64;
                ChipGeometry {
                    index: i,
                    pos_m: Vector3::new((col - 1.5) * 0.012, (row - 1.5) * 0.012, 0.0016),
                    axes: if (i / 4 + i % 4) % 2 == 0 {
                        AxisMap::IDENTITY
                    } else {
                        rot90
                    },
                }
            })
            .collect();
        BoardGeometry { chips }
    }

    pub fn len(&self) -> usize {
        self.chips.len()
    }

    pub fn is_empty(&self) -> bool {
        self.chips.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_map_from_the_manual() {
        let m: AxisMap = "-Y+X+Z".parse().unwrap();
        let c = m.chip_to_board();
        // chip x is board -y
        assert_eq!(c * Vector3::x(), -Vector3::y());
        assert_eq!(c * Vector3::y(), Vector3::x());
        assert_eq!(m.to_string(), "-Y+X+Z");
        assert!("+X+X+Z".parse::<AxisMap>().is_err());
        assert!(
            "+Y+X+Z"
                .parse::<AxisMap>()
                .unwrap_err()
                .contains("proper rotation")
        );
        assert!("+X+Y".parse::<AxisMap>().is_err());
    }

    #[test]
    fn signed_axis_parse_and_nearest() {
        assert_eq!("-Y".parse::<SignedAxis>().unwrap(), SignedAxis::NY);
        assert_eq!("+z".parse::<SignedAxis>().unwrap(), SignedAxis::PZ);
        assert!("W".parse::<SignedAxis>().is_err());
        assert_eq!(
            SignedAxis::nearest(&Vector3::new(0.1, -0.9, 0.3)),
            SignedAxis::NY
        );
    }
}
