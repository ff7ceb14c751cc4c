//! Synthetic polar scenes for tests, benchmarks and examples: point-like blobs rendered
//! straight into a range-azimuth map (no signal model), with exponential speckle noise.

use super::ScanGeometry;
use egoradar_types::msg::Detection;
use egoradar_types::Se2;

/// A point reflector in the world frame; `power` is its linear power at 1 m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    pub x_m: f64,
    pub y_m: f64,
    /// Height above the radar (negative: below). Seen at its slant range and at the
    /// azimuth a linear array gives it, asin(sin β · cos el).
    pub z_m: f64,
    pub power: f64,
}

/// Gaussian point-spread function of the map, in range and azimuth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Psf {
    pub range_sigma_m: f64,
    pub azimuth_sigma_rad: f64,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Where a world point appears in the radar frame of a platform at `pose`.
/// Slant range, map azimuth and elevation (behind the radar: an azimuth beyond ±90°).
fn in_radar(mount: Se2, pose: Se2, b: &Blob) -> (f64, f64, f64) {
    let q = pose
        .compose(&mount)
        .inverse()
        .transform_point([b.x_m, b.y_m]);
    if b.z_m == 0.0 {
        return (q[0].hypot(q[1]), q[1].atan2(q[0]), 0.0);
    }
    let r = (q[0] * q[0] + q[1] * q[1] + b.z_m * b.z_m).sqrt();
    let az = if q[0] >= 0.0 {
        (q[1] / r).asin()
    } else {
        std::f64::consts::PI
    };
    (r, az, (b.z_m / r).asin())
}

/// Blobs over a noise floor of mean `noise_power`.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub blobs: Vec<Blob>,
    pub psf: Psf,
    pub noise_power: f64,
}

impl Scene {
    /// Render the scene seen from the platform at `pose` into linear power
    /// `[range][azimuth]` (R⁻⁴ spreading, seeded speckle).
    pub fn render(&self, g: &ScanGeometry, mount: Se2, pose: Se2, seed: u64, out: &mut Vec<f32>) {
        self.render_with_gain(g, mount, pose, seed, 0.0, out)
    }

    /// [`Scene::render`] through an antenna whose two-way power gain is `cos^q(θ)` at
    /// azimuth θ (a radar's element pattern: fixed in the radar frame, so it does not
    /// move with the scene when the platform turns). `q = 0` is [`Scene::render`].
    pub fn render_with_gain(
        &self,
        g: &ScanGeometry,
        mount: Se2,
        pose: Se2,
        seed: u64,
        gain_cos_power: f64,
        out: &mut Vec<f32>,
    ) {
        let (nr, na, psf) = (g.n_range, g.n_azimuth, self.psf);
        out.clear();
        out.resize(nr * na, 0.0);
        let az: Vec<f64> = (0..na).map(|a| g.angle_of_bin(a as f64)).collect();
        let gain: Vec<f64> = az
            .iter()
            .map(|a| a.cos().max(0.0).powf(gain_cos_power))
            .collect();
        for b in &self.blobs {
            let (r, th, _) = in_radar(mount, pose, b);
            if th.abs() > std::f64::consts::FRAC_PI_2 || r < g.range_bin_m {
                continue;
            }
            let amp = b.power / r.max(0.5).powi(4);
            let reach = (4.0 * psf.range_sigma_m / g.range_bin_m).ceil() as isize;
            let rc = (r / g.range_bin_m).round() as isize;
            for ri in (rc - reach).max(0)..=(rc + reach).min(nr as isize - 1) {
                let dr = (ri as f64 * g.range_bin_m - r) / psf.range_sigma_m;
                let wr = (-0.5 * dr * dr).exp();
                let row = &mut out[ri as usize * na..(ri as usize + 1) * na];
                for ((v, &a), &ga) in row.iter_mut().zip(&az).zip(&gain) {
                    let da = (a - th) / psf.azimuth_sigma_rad;
                    if da.abs() < 5.0 {
                        *v += (amp * ga * wr * (-0.5 * da * da).exp()) as f32;
                    }
                }
            }
        }
        for (i, v) in out.iter_mut().enumerate() {
            let u = (splitmix(seed ^ splitmix(i as u64)) >> 11) as f64 / (1u64 << 53) as f64;
            *v += (-(1.0 - u).ln() * self.noise_power) as f32;
        }
    }

    /// The blobs visible from `pose` as keypoints (radar-frame range and azimuth,
    /// `base_link` x and y, power in dB), in the order given.
    pub fn keypoints(&self, g: &ScanGeometry, mount: Se2, pose: Se2) -> Vec<Detection> {
        keypoints(g, mount, pose, &self.blobs)
    }
}

/// The blobs visible from `pose` as keypoints (radar-frame range and azimuth,
/// `base_link` x and y, power in dB), in the order given.
fn keypoints(g: &ScanGeometry, mount: Se2, pose: Se2, blobs: &[Blob]) -> Vec<Detection> {
    blobs
        .iter()
        .filter_map(|b| {
            let (r, th, el) = in_radar(mount, pose, b);
            g.bin_of_range(r)?;
            let ab = g.bin_of_angle(th)?;
            let p = pose.inverse().transform_point([b.x_m, b.y_m]);
            let power = b.power / r.max(0.5).powi(4);
            Some(Detection {
                range_m: r as f32,
                azimuth_rad: th as f32,
                x_m: p[0] as f32,
                y_m: p[1] as f32,
                power_db: (10.0 * power.log10()) as f32,
                range_bin: (r / g.range_bin_m) as f32,
                azimuth_bin: ab as f32,
                elevation_rad: el as f32,
                ..Default::default()
            })
        })
        .collect()
}
