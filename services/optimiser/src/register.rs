//! Correlative registration of two point sets over a wide window (Olson's correlative scan
//! matching, coarse to fine): the older set is rasterised into a likelihood grid (each cell
//! the Gaussian of its distance to the nearest point), and every pose of the window is scored
//! by the mean likelihood of the newer points placed by it. The window is searched
//! exhaustively, so a drifted estimate (metres, tens of degrees) is no obstacle, and the second
//! best peak away from the best one is reported: in aisles of identical shelving a match is
//! only trusted when it is clearly better than every other placement.

use egoradar_types::Se2;
use serde::{Deserialize, Serialize};

/// Settings of [`register`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationConfig {
    /// Likelihood grid cell, m.
    pub cell_m: f64,
    /// Standard deviation of the likelihood around each older point, m.
    pub sigma_m: f64,
    /// Half-widths of the window around the initial pose: translation (m) and yaw (deg).
    pub max_translation_m: f64,
    pub max_rotation_deg: f64,
    /// Coarse steps (the fine search refines the best coarse pose by a quarter of them).
    pub coarse_step_m: f64,
    pub coarse_step_deg: f64,
    /// The second peak is the best pose at least this far (m) from the best one ...
    pub peak_separation_m: f64,
    /// ... and within this of the initial pose (m): a placement the prior rules out (farther
    /// than the drift can explain) is no rival.
    pub ambiguity_radius_m: f64,
    /// Newer points used at most (evenly subsampled), for a bounded cost.
    pub max_points: usize,
    /// A newer point within this distance of an older one, after registration, is an inlier.
    pub inlier_distance_m: f64,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            cell_m: 0.1,
            sigma_m: 0.15,
            max_translation_m: 2.0,
            max_rotation_deg: 15.0,
            coarse_step_m: 0.2,
            coarse_step_deg: 1.0,
            peak_separation_m: 1.0,
            ambiguity_radius_m: 3.0,
            max_points: 300,
            inlier_distance_m: 0.25,
        }
    }
}

impl RegistrationConfig {
    /// The offending field and why.
    pub fn validate(&self) -> Result<(), String> {
        all_positive(
            "registration",
            &[
                ("cell_m", self.cell_m),
                ("sigma_m", self.sigma_m),
                ("coarse_step_m", self.coarse_step_m),
                ("coarse_step_deg", self.coarse_step_deg),
                ("inlier_distance_m", self.inlier_distance_m),
            ],
        )?;
        let non_neg = [
            ("max_translation_m", self.max_translation_m),
            ("max_rotation_deg", self.max_rotation_deg),
            ("peak_separation_m", self.peak_separation_m),
        ];
        for (name, v) in non_neg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("registration.{name} must be at least 0, got {v}"));
            }
        }
        if self.max_rotation_deg > 180.0 || self.max_translation_m > 50.0 {
            return Err("registration window: at most ±50 m and ±180°".into());
        }
        if self.max_points < 3 {
            return Err("registration.max_points must be at least 3".into());
        }
        Ok(())
    }
}

/// `Err` naming the first of `fields` (in settings `section`) that is not positive and finite.
pub(crate) fn all_positive(section: &str, fields: &[(&str, f64)]) -> Result<(), String> {
    match fields.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
        Some((name, v)) => Err(format!("{section}.{name} must be positive, got {v}")),
        None => Ok(()),
    }
}

/// The registration of the newer set against the older one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// The newer set's frame in the older set's frame (the newer pose relative to the older).
    pub pose: Se2,
    /// Mean likelihood (0–1) of the newer points at `pose`.
    pub score: f64,
    /// The best pose at least `peak_separation_m` from `pose`, and its score (0 if none).
    pub second_pose: Se2,
    pub second_score: f64,
    /// Newer points (of those used) within `inlier_distance_m` of an older point, and their
    /// share.
    pub inliers: usize,
    pub inlier_fraction: f64,
    /// Points used from the newer set.
    pub points: usize,
}

impl Registration {
    /// second / best: 1 is a tie (ambiguous), 0 is unique.
    pub fn ambiguity(&self) -> f64 {
        if self.score > 0.0 {
            self.second_score / self.score
        } else {
            1.0
        }
    }
}

/// A likelihood grid over the older points.
struct Grid {
    x0: f64,
    y0: f64,
    inv_cell: f64,
    w: usize,
    h: usize,
    v: Vec<f32>,
}

impl Grid {
    fn new(points: &[[f64; 2]], cell: f64, sigma: f64) -> Option<Self> {
        let reach = 3.0 * sigma;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in points {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if !(lo[0].is_finite() && hi[0].is_finite() && lo[1].is_finite() && hi[1].is_finite()) {
            return None;
        }
        let (x0, y0) = (lo[0] - reach - cell, lo[1] - reach - cell);
        let w = ((hi[0] + reach + cell - x0) / cell).ceil() as usize + 1;
        let h = ((hi[1] + reach + cell - y0) / cell).ceil() as usize + 1;
        if w.saturating_mul(h) > 16_000_000 {
            return None;
        }
        let mut v = vec![0.0f32; w * h];
        let r = (reach / cell).ceil() as i64;
        let inv2s2 = 1.0 / (2.0 * sigma * sigma);
        for p in points {
            let (cx, cy) = ((p[0] - x0) / cell, (p[1] - y0) / cell);
            let (ix, iy) = (cx.round() as i64, cy.round() as i64);
            for dy in -r..=r {
                let y = iy + dy;
                if y < 0 || y >= h as i64 {
                    continue;
                }
                for dx in -r..=r {
                    let x = ix + dx;
                    if x < 0 || x >= w as i64 {
                        continue;
                    }
                    let (ex, ey) = ((x as f64 - cx) * cell, (y as f64 - cy) * cell);
                    let l = (-(ex * ex + ey * ey) * inv2s2).exp() as f32;
                    let c = &mut v[y as usize * w + x as usize];
                    if l > *c {
                        *c = l;
                    }
                }
            }
        }
        Some(Self {
            x0,
            y0,
            inv_cell: 1.0 / cell,
            w,
            h,
            v,
        })
    }

    #[inline]
    fn at(&self, x: f64, y: f64) -> f32 {
        let ix = ((x - self.x0) * self.inv_cell).round();
        let iy = ((y - self.y0) * self.inv_cell).round();
        if ix < 0.0 || iy < 0.0 || ix >= self.w as f64 || iy >= self.h as f64 {
            return 0.0;
        }
        self.v[iy as usize * self.w + ix as usize]
    }
}

/// Score of the rotated points `rot` (already rotated by the pose's yaw) translated by (tx, ty).
fn score(grid: &Grid, rot: &[[f64; 2]], tx: f64, ty: f64) -> f64 {
    let s: f32 = rot.iter().map(|p| grid.at(p[0] + tx, p[1] + ty)).sum();
    f64::from(s) / rot.len().max(1) as f64
}

fn rotated(points: &[[f64; 2]], yaw: f64) -> Vec<[f64; 2]> {
    let (s, c) = yaw.sin_cos();
    points
        .iter()
        .map(|p| [c * p[0] - s * p[1], s * p[0] + c * p[1]])
        .collect()
}

/// A window of poses around `centre`: ±`half_steps_t` steps of `step_m` in x and y, ±
/// `half_steps_r` steps of `step_deg` in yaw.
struct Window {
    centre: Se2,
    half_steps_t: i64,
    step_m: f64,
    half_steps_r: i64,
    step_deg: f64,
}

impl Window {
    /// The pose at step indices [rotation, y, x] (the centre's components plus the steps, not
    /// normalised).
    fn pose(&self, [ir, iy, ix]: [i64; 3]) -> Se2 {
        Se2 {
            x: self.centre.x + ix as f64 * self.step_m,
            y: self.centre.y + iy as f64 * self.step_m,
            yaw: self.centre.yaw + (ir as f64 * self.step_deg).to_radians(),
        }
    }

    /// Score every pose of the window: `visit(indices, pose, score)`, rotation outermost.
    fn scan(&self, grid: &Grid, newer: &[[f64; 2]], mut visit: impl FnMut([i64; 3], Se2, f64)) {
        let (nt, nr) = (self.half_steps_t, self.half_steps_r);
        for ir in -nr..=nr {
            let yaw = self.pose([ir, 0, 0]).yaw;
            let rot = rotated(newer, yaw);
            for iy in -nt..=nt {
                for ix in -nt..=nt {
                    let pose = self.pose([ir, iy, ix]);
                    visit([ir, iy, ix], pose, score(grid, &rot, pose.x, pose.y));
                }
            }
        }
    }
}

/// Register `newer` against `older` in a window around `initial` (the newer frame's pose in
/// the older frame); `Err` says why not (too few points, a degenerate set, a bad window).
pub fn register(
    older: &[[f64; 2]],
    newer: &[[f64; 2]],
    initial: Se2,
    cfg: &RegistrationConfig,
) -> Result<Registration, String> {
    cfg.validate()?;
    if ![initial.x, initial.y, initial.yaw]
        .iter()
        .all(|v| v.is_finite())
    {
        return Err("initial pose is not finite".into());
    }
    let finite = |p: &&[f64; 2]| p[0].is_finite() && p[1].is_finite();
    let older: Vec<[f64; 2]> = older.iter().filter(finite).copied().collect();
    let all_newer: Vec<[f64; 2]> = newer.iter().filter(finite).copied().collect();
    if older.len() < 3 || all_newer.len() < 3 {
        return Err(format!(
            "too few points ({} older, {} newer)",
            older.len(),
            all_newer.len()
        ));
    }
    let stride = all_newer.len().div_ceil(cfg.max_points);
    let newer: Vec<[f64; 2]> = all_newer.iter().step_by(stride).copied().collect();
    let grid = Grid::new(&older, cfg.cell_m, cfg.sigma_m).ok_or("older set spans too much")?;

    let coarse_window = Window {
        centre: initial,
        half_steps_t: (cfg.max_translation_m / cfg.coarse_step_m).floor() as i64,
        step_m: cfg.coarse_step_m,
        half_steps_r: (cfg.max_rotation_deg / cfg.coarse_step_deg).floor() as i64,
        step_deg: cfg.coarse_step_deg,
    };
    let (nt, nr) = (coarse_window.half_steps_t, coarse_window.half_steps_r);
    let side = (2 * nt + 1) as usize;
    // Coarse scores, [rotation][ty][tx], kept for the second peak.
    let mut coarse = vec![0.0f64; (2 * nr + 1) as usize * side * side];
    let mut best = (f64::NEG_INFINITY, 0i64, 0i64, 0i64);
    coarse_window.scan(&grid, &newer, |[ir, iy, ix], _, s| {
        coarse[((ir + nr) as usize * side + (iy + nt) as usize) * side + (ix + nt) as usize] = s;
        if s > best.0 {
            best = (s, ir, iy, ix);
        }
    });
    let (_, br, by, bx) = best;
    // The second peak: the best coarse pose far enough from the best one.
    let sep2 = (cfg.peak_separation_m / cfg.coarse_step_m).powi(2);
    let rad2 = (cfg.ambiguity_radius_m / cfg.coarse_step_m).powi(2);
    let mut second = (0.0f64, br, by, bx);
    for ir in -nr..=nr {
        for iy in -nt..=nt {
            for ix in -nt..=nt {
                if ((iy - by).pow(2) + (ix - bx).pow(2)) as f64 >= sep2
                    && (iy * iy + ix * ix) as f64 <= rad2
                {
                    let k = ((ir + nr) as usize * side + (iy + nt) as usize) * side
                        + (ix + nt) as usize;
                    if coarse[k] > second.0 {
                        second = (coarse[k], ir, iy, ix);
                    }
                }
            }
        }
    }
    // Fine: a quarter of the coarse steps around the best coarse pose.
    let fine_window = Window {
        centre: coarse_window.pose([br, by, bx]),
        half_steps_t: 4,
        step_m: 0.25 * cfg.coarse_step_m,
        half_steps_r: 4,
        step_deg: 0.25 * cfg.coarse_step_deg,
    };
    let mut fine = (f64::NEG_INFINITY, fine_window.centre);
    fine_window.scan(&grid, &newer, |_, pose, s| {
        if s > fine.0 {
            fine = (s, pose);
        }
    });
    let pose = Se2::new(fine.1.x, fine.1.y, fine.1.yaw);
    let placed = rotated(&newer, pose.yaw);
    let inlier_l = (-(cfg.inlier_distance_m.powi(2)) / (2.0 * cfg.sigma_m.powi(2))).exp() as f32;
    let inliers = placed
        .iter()
        .filter(|p| grid.at(p[0] + pose.x, p[1] + pose.y) >= inlier_l)
        .count();
    let (_, sr, sy, sx) = second;
    Ok(Registration {
        pose,
        score: fine.0,
        second_pose: {
            let p = coarse_window.pose([sr, sy, sx]);
            Se2::new(p.x, p.y, p.yaw)
        },
        second_score: second.0,
        inliers,
        inlier_fraction: inliers as f64 / newer.len() as f64,
        points: newer.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random scatterers in a 16 × 10 m box, seen from a frame at `pose`: their coordinates in
    /// that frame, with noise.
    fn scene(n: usize, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [rng.gen_range(-8.0..8.0), rng.gen_range(-5.0..5.0)])
            .collect()
    }

    fn seen_from(world: &[[f64; 2]], pose: Se2, noise: f64, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let inv = pose.inverse();
        world
            .iter()
            .map(|p| {
                let q = inv.transform_point(*p);
                [
                    q[0] + rng.gen_range(-noise..=noise),
                    q[1] + rng.gen_range(-noise..=noise),
                ]
            })
            .collect()
    }

    #[test]
    fn a_drifted_revisit_is_found_across_the_window() {
        let world = scene(150, 1);
        let truth = Se2::new(1.3, -0.9, 11f64.to_radians());
        let newer = seen_from(&world, truth, 0.03, 2);
        // The estimate is 1.3 m and 11° off: far beyond an ICP basin among 150 points.
        let r = register(
            &world,
            &newer,
            Se2::IDENTITY,
            &RegistrationConfig::default(),
        )
        .unwrap();
        assert!(
            (r.pose.x - truth.x).hypot(r.pose.y - truth.y) < 0.06,
            "{:?}",
            r.pose
        );
        assert!(
            (r.pose.yaw - truth.yaw).abs().to_degrees() < 0.4,
            "{:?}",
            r.pose
        );
        assert!(r.inlier_fraction > 0.9, "{r:?}");
        assert!(r.ambiguity() < 0.5, "{r:?}");
    }

    #[test]
    fn the_reverse_direction_is_found_from_a_turned_estimate() {
        let world = scene(150, 3);
        let truth = Se2::new(6.0, 0.4, std::f64::consts::PI - 4f64.to_radians());
        let newer = seen_from(&world, truth, 0.03, 4);
        let initial = Se2::new(5.0, 0.0, std::f64::consts::PI);
        let r = register(&world, &newer, initial, &RegistrationConfig::default()).unwrap();
        assert!(
            (r.pose.x - truth.x).hypot(r.pose.y - truth.y) < 0.06,
            "{:?}",
            r.pose
        );
        let dyaw = egoradar_types::frames::wrap_angle(r.pose.yaw - truth.yaw);
        assert!(dyaw.abs().to_degrees() < 0.4, "{:?}", r.pose);
    }

    #[test]
    fn a_periodic_scene_is_ambiguous() {
        // Identical posts every 1.5 m along x: a shift by one period fits as well as the truth.
        let world: Vec<[f64; 2]> = (-6..=6)
            .flat_map(|i| [[1.5 * i as f64, 1.2], [1.5 * i as f64, -1.2]])
            .collect();
        let newer = seen_from(&world, Se2::new(0.2, 0.0, 0.0), 0.0, 5);
        let r = register(
            &world,
            &newer,
            Se2::IDENTITY,
            &RegistrationConfig::default(),
        )
        .unwrap();
        assert!(r.ambiguity() > 0.8, "{r:?}");
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let c = RegistrationConfig::default();
        assert!(register(&[[0.0, 0.0]], &[[0.0, 0.0]; 5], Se2::IDENTITY, &c).is_err());
        let nan = [[f64::NAN, 0.0]; 10];
        assert!(register(&nan, &nan, Se2::IDENTITY, &c).is_err());
        let pts = scene(20, 6);
        assert!(register(&pts, &pts, Se2::new(f64::NAN, 0.0, 0.0), &c).is_err());
        let far = [[0.0, 0.0], [1e6, 0.0], [0.0, 1e6], [1.0, 1.0]];
        assert!(register(&far, &pts, Se2::IDENTITY, &c).is_err());
        for bad in [
            RegistrationConfig { cell_m: 0.0, ..c },
            RegistrationConfig {
                max_rotation_deg: f64::NAN,
                ..c
            },
            RegistrationConfig { max_points: 1, ..c },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
