//! ROI-correlation grid-search odometry (seed 001 §2.3, §4).
//!
//! Keypoints are the OS-CFAR detections of the previous frame's range-Doppler map. Around
//! each, a region of interest (ROI) of `±h_r` range bins × `±h_a` azimuth bins of the
//! previous range-azimuth map is taken. For every candidate motion of the platform, every
//! ROI cell is moved, as a static point, into the current frame (a point `p` seen before a
//! platform step `T` appears at `T⁻¹·p` after it), the current map is sampled there by
//! bilinear interpolation in (range bin, azimuth bin), and the candidate is scored by the
//! Pearson correlation of all previous ROI samples concatenated with all moved samples
//! concatenated. Everything stays in polar coordinates (no Cartesian scan conversion); an
//! azimuth is turned into a fractional bin through the grid's own inverse (`asin` grids are
//! handled in sine space), so non-uniform angle bins are respected.
//!
//! The search is a coarse grid then a finer grid around its best (both centred on the
//! caller's prediction, e.g. constant velocity), scored in parallel with rayon. A quadratic
//! fitted to the fine scores around the peak gives a sub-grid refinement and, through its
//! Hessian, the covariance. Flat, ambiguous or weak score surfaces give `valid = false`.
//!
//! The candidates are searched as the *radar's* motion in its own frame (identical to the
//! platform's motion when the radar sits at `base_link`) because then a rotation is (in the
//! plane) a pure shift of every point's azimuth about a fixed centre, and for a point above
//! or below the radar a shift scaled by a per-point gain: each ROI point's range and
//! direction from a candidate translation are computed once and reused for all rotations
//! (see the
//! `kernel` submodule for how the scorer is organised, and [`Scorer`] for the plain
//! reference it is tested against). The result is converted to the platform step through
//! the mount.

// One concern per file: what is searched (config), what is matched (scan: the map's geometry
// and the ROIs), how (search: coarse and fine grids, peak fit; kernel: the SIMD scorer), what
// comes out (result), and the frame-to-frame driver (keyframes, Doppler, integration).
mod config;
mod driver;
mod kernel;
mod result;
mod scan;
mod search;
mod view;

pub use config::*;
pub use driver::*;
pub use result::*;
pub use scan::*;
pub use search::*;

pub mod synthetic;

#[cfg(test)]
mod tests {
    use super::search::{platform_step, radar_step, Evaluated};
    use super::*;
    use egoradar_types::frames::wrap_angle;
    use egoradar_types::Se2;
    use nalgebra::{Matrix3, Vector3};

    #[test]
    fn fast_atan2_matches_std() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let a = i as f32 * std::f32::consts::PI / 1000.0 - std::f32::consts::PI;
            for r in [0.01f32, 1.0, 37.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let e = wrap_angle((fast_atan2(y, x) - y.atan2(x)) as f64).abs() as f32;
                worst = worst.max(e);
            }
        }
        assert!(worst < 2e-5, "worst {worst}");
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
    }

    #[test]
    fn mount_round_trip_and_jacobian() {
        let m = Se2::new(0.3, -0.1, 0.2);
        let t = Se2::new(0.4, 0.05, 0.08);
        let s = radar_step(&m, &t);
        let (back, _) = platform_step(&m, &s, &Matrix3::zeros());
        assert!((back.x - t.x).abs() < 1e-12 && (back.y - t.y).abs() < 1e-12);
        assert!((back.yaw - t.yaw).abs() < 1e-12);
        // Jacobian against finite differences.
        let cov = Matrix3::new(1e-4, 1e-5, 2e-6, 1e-5, 2e-4, 0.0, 2e-6, 0.0, 3e-5);
        let (_, c) = platform_step(&m, &s, &cov);
        let f = |v: [f64; 3]| {
            let (p, _) = platform_step(
                &m,
                &Se2 {
                    x: v[0],
                    y: v[1],
                    yaw: v[2],
                },
                &Matrix3::zeros(),
            );
            [p.x, p.y, p.yaw]
        };
        let mut j = Matrix3::zeros();
        let h = 1e-7;
        for k in 0..3 {
            let mut a = [s.x, s.y, s.yaw];
            let mut b = a;
            a[k] += h;
            b[k] -= h;
            let (fa, fb) = (f(a), f(b));
            for r in 0..3 {
                j[(r, k)] = (fa[r] - fb[r]) / (2.0 * h);
            }
        }
        assert!((c - j * cov * j.transpose()).norm() < 1e-10);
    }

    /// Mean ratio of estimated to true yaw over pure rotations of 3–7° (either way) of
    /// random scenes rendered through a two-way `cos^q` element pattern, and the RMS yaw
    /// error, degrees.
    fn turn_ratio(q: f64, cfg: &GridSearchConfig, scenes: u64) -> (f64, f64) {
        use super::synthetic::{Blob, Psf, Scene};
        let g = ScanGeometry::new(
            256,
            181,
            0.078,
            AzimuthGrid::UniformAngle {
                first_rad: -90f64.to_radians(),
                step_rad: 1f64.to_radians(),
            },
        )
        .unwrap();
        let mut m = GridMatcher::new(cfg.clone()).unwrap();
        let mut s = 12345u64;
        let mut rnd = |lo: f64, hi: f64| {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            lo + (hi - lo) * ((s >> 11) as f64 / (1u64 << 53) as f64)
        };
        let (mut ratio, mut sq, mut n) = (0.0, 0.0, 0);
        for k in 0..scenes {
            let scene = Scene {
                blobs: (0..60)
                    .map(|_| Blob {
                        x_m: rnd(1.5, 16.0),
                        y_m: rnd(-12.0, 12.0),
                        z_m: 0.0,
                        power: 10f64.powf(rnd(4.0, 6.5)),
                    })
                    .collect(),
                psf: Psf {
                    range_sigma_m: 0.09,
                    azimuth_sigma_rad: 2.5f64.to_radians(),
                },
                noise_power: 1.0,
            };
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let yaw = sign * rnd(3.0, 7.0).to_radians();
            let mut p = Vec::new();
            scene.render_with_gain(&g, Se2::IDENTITY, Se2::IDENTITY, 2 * k, q, &mut p);
            let prev = Scan::from_power(g, 0, &p, Se2::IDENTITY, cfg).unwrap();
            let turned = Se2::new(0.0, 0.0, yaw);
            scene.render_with_gain(&g, Se2::IDENTITY, turned, 2 * k + 1, q, &mut p);
            let curr = Scan::from_power(g, 1, &p, Se2::IDENTITY, cfg).unwrap();
            let kps = scene.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
            let r = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
            assert!(r.is_valid(), "{r:?}");
            ratio += r.step.yaw / yaw;
            sq += (r.step.yaw - yaw).to_degrees().powi(2);
            n += 1;
        }
        (ratio / n as f64, (sq / n as f64).sqrt())
    }

    /// The known bias behind the warehouse flights' turn underestimate: an element pattern
    /// fixed in the radar frame shrinks pure turns on synthetic scans (measured with 64
    /// scenes: ×1.007 without a pattern, ×0.969 with cos², ×0.944 with cos⁴). Slow (a few
    /// hundred grid searches), so on demand: `cargo test --release -p egoradar-matcher --lib
    /// turn_bias -- --ignored --nocapture`. When a fix lands, the bounds below tighten.
    #[test]
    #[ignore = "slow: a few hundred grid searches; documents a known bias"]
    fn turn_bias_from_an_element_pattern() {
        let cfg = GridSearchConfig::default();
        let ratios: Vec<f64> = [0.0, 2.0, 4.0]
            .iter()
            .map(|&q| {
                let (ratio, rms) = turn_ratio(q, &cfg, 64);
                println!(
                    "two-way cos^{q} pattern: estimated / true turn {ratio:.4}, rms {rms:.3}°"
                );
                ratio
            })
            .collect();
        assert!((ratios[0] - 1.0).abs() < 0.02, "no pattern: {}", ratios[0]);
        assert!(ratios[1] < ratios[0] && ratios[2] < ratios[1], "{ratios:?}");
    }

    #[test]
    fn quadratic_fit_recovers_a_known_peak() {
        let m = GridMatcher::new(GridSearchConfig::default()).unwrap();
        let mut ev = Evaluated {
            centre: [0.0; 3],
            steps: [1.0; 3],
            sides: [1, 1, 1],
            scores: vec![0.0; 27],
        };
        let peak = Vector3::new(0.3, -0.2, 0.1);
        let a = Matrix3::new(0.5, 0.1, 0.0, 0.1, 0.4, 0.05, 0.0, 0.05, 0.3);
        for f in 0..27 {
            let i = ev.coords(f);
            let u = Vector3::new(i[0] as f64 - 1.0, i[1] as f64 - 1.0, i[2] as f64 - 1.0) - peak;
            ev.scores[f] = (0.9 - (u.transpose() * a * u)[0]) as f32;
        }
        let (off, neg_h) = m.fit_peak(&ev, [1, 1, 1]).unwrap();
        assert!((off - peak).norm() < 1e-5, "{off}");
        assert!((neg_h - 2.0 * a).norm() < 1e-5);
    }
}
