//! Planar frames (REP 103/105): SE(2) poses in `odom`/`map`, and TUM trajectory files.

/// A rigid planar transform / pose: rotation by `yaw` (counter-clockwise), then translation.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Se2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// Wrap an angle to (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut w = a.rem_euclid(two_pi);
    if w > std::f64::consts::PI {
        w -= two_pi;
    }
    w
}

impl Se2 {
    pub const IDENTITY: Se2 = Se2 {
        x: 0.0,
        y: 0.0,
        yaw: 0.0,
    };
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self {
            x,
            y,
            yaw: wrap_angle(yaw),
        }
    }
    /// `self ∘ other`: apply `other` in `self`'s frame.
    pub fn compose(&self, other: &Se2) -> Se2 {
        let (s, c) = self.yaw.sin_cos();
        Se2::new(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.yaw + other.yaw,
        )
    }
    pub fn inverse(&self) -> Se2 {
        let (s, c) = self.yaw.sin_cos();
        Se2::new(-c * self.x - s * self.y, s * self.x - c * self.y, -self.yaw)
    }
    /// The transform from `self` to `other`: `self⁻¹ ∘ other`.
    pub fn between(&self, other: &Se2) -> Se2 {
        self.inverse().compose(other)
    }
    /// Map a point from this frame into the parent frame.
    pub fn transform_point(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }
}

/// One TUM trajectory line: `t x y z qx qy qz qw` (t in seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TumPose {
    pub stamp_ns: u64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

/// One TUM line, newline-terminated (a planar pose: rotation about z only).
pub fn tum_line(p: &TumPose) -> String {
    let (qz, qw) = ((0.5 * p.yaw).sin(), (0.5 * p.yaw).cos());
    format!(
        "{}.{:09} {:.6} {:.6} {:.6} 0 0 {:.9} {:.9}\n",
        p.stamp_ns / 1_000_000_000,
        p.stamp_ns % 1_000_000_000,
        p.x,
        p.y,
        p.z,
        qz,
        qw
    )
}

/// The header comment of a TUM file of `base_link` poses in `frame` (`odom` or `map`).
pub fn tum_header(frame: &str) -> String {
    format!(
        "# pose of base_link in {frame} (REP 105), rotation about z only\n\
         # timestamp tx ty tz qx qy qz qw\n"
    )
}

/// Format poses of `base_link` in `frame` as a TUM file, with its header comment.
pub fn format_tum(frame: &str, poses: &[TumPose]) -> String {
    let mut out = String::with_capacity(poses.len() * 80 + 120);
    out.push_str(&tum_header(frame));
    for p in poses {
        out.push_str(&tum_line(p));
    }
    out
}

/// A TUM file written pose by pose as a run goes, each line flushed so a crash loses none.
/// A restarted writer appends to what its earlier instance wrote (`append`); a new file
/// starts with the header comment, which names `frame`.
pub struct TumFile(std::io::BufWriter<std::fs::File>);

impl TumFile {
    pub fn open(path: &std::path::Path, frame: &str, append: bool) -> std::io::Result<Self> {
        use std::io::Write;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(append)
            .write(true)
            .truncate(!append)
            .open(path)?;
        let fresh = file.metadata()?.len() == 0;
        let mut out = std::io::BufWriter::new(file);
        if fresh {
            out.write_all(tum_header(frame).as_bytes())?;
        }
        Ok(Self(out))
    }

    pub fn write(&mut self, pose: &TumPose) -> std::io::Result<()> {
        use std::io::Write;
        self.0.write_all(tum_line(pose).as_bytes())?;
        self.0.flush()
    }
}

/// An error reading a TUM file, with its line number.
#[derive(Debug, thiserror::Error)]
#[error("TUM line {line}: {reason}")]
pub struct TumError {
    pub line: usize,
    pub reason: String,
}

/// Parse a TUM file; yaw from the quaternion (planar assumption).
pub fn parse_tum(text: &str) -> Result<Vec<TumPose>, TumError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = l
            .split_whitespace()
            .map(|f| f.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| TumError {
                line: line_no,
                reason: format!("not a number: {e}"),
            })?;
        if v.len() != 8 {
            return Err(TumError {
                line: line_no,
                reason: format!("expected 8 fields, found {}", v.len()),
            });
        }
        if v.iter().any(|x| !x.is_finite()) || v[0] < 0.0 {
            return Err(TumError {
                line: line_no,
                reason: "non-finite value or negative time".into(),
            });
        }
        let (qx, qy, qz, qw) = (v[4], v[5], v[6], v[7]);
        let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
        out.push(TumPose {
            stamp_ns: (v[0] * 1e9).round() as u64,
            x: v[1],
            y: v[2],
            z: v[3],
            yaw,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: &Se2, b: &Se2) -> bool {
        (a.x - b.x).abs() < 1e-9
            && (a.y - b.y).abs() < 1e-9
            && wrap_angle(a.yaw - b.yaw).abs() < 1e-9
    }

    #[test]
    fn quarter_turn_then_forward_goes_left() {
        let turn = Se2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let fwd = Se2::new(1.0, 0.0, 0.0);
        let p = turn.compose(&fwd);
        assert!(close(&p, &Se2::new(0.0, 1.0, std::f64::consts::FRAC_PI_2)));
    }

    proptest! {
        #[test]
        fn composition_is_associative(a in prop::array::uniform3(-5.0..5.0f64), b in prop::array::uniform3(-5.0..5.0f64), c in prop::array::uniform3(-5.0..5.0f64)) {
            let (a, b, c) = (Se2::new(a[0], a[1], a[2]), Se2::new(b[0], b[1], b[2]), Se2::new(c[0], c[1], c[2]));
            prop_assert!(close(&a.compose(&b).compose(&c), &a.compose(&b.compose(&c))));
        }

        #[test]
        fn inverse_cancels_and_between_recovers(a in prop::array::uniform3(-5.0..5.0f64), b in prop::array::uniform3(-5.0..5.0f64)) {
            let (a, b) = (Se2::new(a[0], a[1], a[2]), Se2::new(b[0], b[1], b[2]));
            prop_assert!(close(&a.compose(&a.inverse()), &Se2::IDENTITY));
            prop_assert!(close(&a.compose(&a.between(&b)), &b));
        }

        #[test]
        fn tum_round_trips(x in -100.0..100.0f64, y in -100.0..100.0f64, yaw in -3.1..3.1f64, t in 0u64..10_000_000_000_000) {
            let p = TumPose { stamp_ns: t, x, y, z: 0.7, yaw };
            let back = parse_tum(&format_tum("odom", &[p])).unwrap();
            prop_assert_eq!(back.len(), 1);
            prop_assert_eq!(back[0].stamp_ns, t);
            prop_assert!((back[0].x - x).abs() < 1e-5 && (back[0].yaw - yaw).abs() < 1e-6);
        }
    }

    #[test]
    fn bad_tum_names_the_line() {
        let e = parse_tum("# h\n1 2 3\n").unwrap_err();
        assert_eq!(e.line, 2);
    }
}
