//! Scan geometry (the azimuth axis of a range-azimuth map) and scans (a map with its keypoints' ROIs).

use super::config::{GridSearchConfig, Intensity};
use egoradar_types::msg::{
    RangeAzimuthHeader, AZIMUTH_GRID_UNIFORM_ANGLE, AZIMUTH_GRID_UNIFORM_SINE, FLAG_INVALID,
};
use egoradar_types::Se2;
use std::f64::consts::FRAC_PI_2;

/// The azimuth axis of a range-azimuth map: bin `j` is at `first + j·step`, in angle (rad)
/// or in sin(angle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AzimuthGrid {
    UniformAngle { first_rad: f64, step_rad: f64 },
    UniformSine { first: f64, step: f64 },
}

/// A refused scan: malformed header, mismatched data, impossible axis.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScanError {
    #[error("range-azimuth map field `{field}`: {reason}")]
    Geometry { field: &'static str, reason: String },
    #[error("range-azimuth map has {got} values, its header says {n_range} × {n_azimuth}")]
    Length {
        got: usize,
        n_range: usize,
        n_azimuth: usize,
    },
    #[error("range-azimuth map flagged invalid by its producer")]
    FlaggedInvalid,
}

fn geometry_err(field: &'static str, reason: impl Into<String>) -> ScanError {
    ScanError::Geometry {
        field,
        reason: reason.into(),
    }
}

/// The shape and axes of a range-azimuth map: range bin `r` is at `r · range_bin_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanGeometry {
    pub n_range: usize,
    pub n_azimuth: usize,
    pub range_bin_m: f64,
    pub azimuth: AzimuthGrid,
}

/// Largest map side accepted (bounds the buffers a malformed header could ask for).
pub const MAX_SCAN_BINS: usize = 1 << 14;

impl ScanGeometry {
    pub fn new(
        n_range: usize,
        n_azimuth: usize,
        range_bin_m: f64,
        azimuth: AzimuthGrid,
    ) -> Result<Self, ScanError> {
        if !(2..=MAX_SCAN_BINS).contains(&n_range) {
            return Err(geometry_err(
                "n_range",
                format!("must be in 2..={MAX_SCAN_BINS}, got {n_range}"),
            ));
        }
        if !(2..=MAX_SCAN_BINS).contains(&n_azimuth) {
            return Err(geometry_err(
                "n_azimuth",
                format!("must be in 2..={MAX_SCAN_BINS}, got {n_azimuth}"),
            ));
        }
        if !(range_bin_m.is_finite() && range_bin_m > 0.0) {
            return Err(geometry_err(
                "range_bin_m",
                format!("must be positive and finite, got {range_bin_m}"),
            ));
        }
        let last = (n_azimuth - 1) as f64;
        let (first, step, limit) = match azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => (first_rad, step_rad, FRAC_PI_2),
            AzimuthGrid::UniformSine { first, step } => (first, step, 1.0),
        };
        // A forward-looking array sees the front half-plane only; this also keeps angle
        // arithmetic free of wrap-around.
        let end = first + last * step;
        let tol = 1e-6;
        if !(first.is_finite() && step.is_finite() && step != 0.0)
            || first.abs() > limit + tol
            || end.abs() > limit + tol
        {
            return Err(geometry_err(
                "azimuth_grid",
                format!("first {first}, step {step}: the grid must lie within ±{limit}"),
            ));
        }
        Ok(Self {
            n_range,
            n_azimuth,
            range_bin_m,
            azimuth,
        })
    }

    pub fn from_header(h: &RangeAzimuthHeader) -> Result<Self, ScanError> {
        let (first, step) = (h.azimuth_first as f64, h.azimuth_step as f64);
        let azimuth = match h.azimuth_grid {
            AZIMUTH_GRID_UNIFORM_ANGLE => AzimuthGrid::UniformAngle {
                first_rad: first,
                step_rad: step,
            },
            AZIMUTH_GRID_UNIFORM_SINE => AzimuthGrid::UniformSine { first, step },
            other => {
                return Err(geometry_err(
                    "azimuth_grid",
                    format!("unknown grid kind {other}"),
                ))
            }
        };
        Self::new(
            h.n_range as usize,
            h.n_azimuth as usize,
            h.range_bin_m as f64,
            azimuth,
        )
    }

    /// Azimuth of a (fractional) bin, rad.
    pub fn angle_of_bin(&self, bin: f64) -> f64 {
        match self.azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => first_rad + bin * step_rad,
            AzimuthGrid::UniformSine { first, step } => {
                (first + bin * step).clamp(-1.0, 1.0).asin()
            }
        }
    }

    /// Fractional azimuth bin of an angle through the grid's inverse (`asin` grids in sine
    /// space); `None` outside the grid or behind the radar.
    pub fn bin_of_angle(&self, azimuth_rad: f64) -> Option<f64> {
        if !(azimuth_rad.is_finite() && azimuth_rad.abs() <= FRAC_PI_2 + 1e-9) {
            return None;
        }
        let b = match self.azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => (azimuth_rad - first_rad) / step_rad,
            AzimuthGrid::UniformSine { first, step } => (azimuth_rad.sin() - first) / step,
        };
        let last = (self.n_azimuth - 1) as f64;
        (b >= -1e-9 && b <= last + 1e-9).then(|| b.clamp(0.0, last))
    }

    /// Fractional range bin of a range; `None` outside the map.
    pub fn bin_of_range(&self, range_m: f64) -> Option<f64> {
        let b = range_m / self.range_bin_m;
        let last = (self.n_range - 1) as f64;
        (b.is_finite() && b >= 0.0 && b <= last).then_some(b)
    }
}

/// One frame's range-azimuth map prepared for matching: normalised values (see
/// [`Intensity`]), row-major with the last row and column duplicated (and a few floats of
/// padding at the end), so that a bilinear read, or a whole vector of a range-interpolated
/// row, has no edge cases. Reloading a scan of the same shape does not allocate.
#[derive(Debug, Clone)]
pub struct Scan {
    pub(super) geometry: ScanGeometry,
    /// Radar pose in `base_link`.
    pub(super) mount: Se2,
    pub(super) stamp_ns: u64,
    /// `(n_range + 1) × (n_azimuth + 1)` values, row-major, then [`GRID_PAD`] zeros.
    pub(super) grid: Vec<f32>,
    /// Cells per row (`n_azimuth + 1`).
    pub(super) stride: usize,
    pub(super) non_finite: usize,
    pub(super) scratch: Vec<f32>,
}

impl Scan {
    /// A scan from linear power `[range][azimuth]`.
    pub fn from_power(
        geometry: ScanGeometry,
        stamp_ns: u64,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<Self, ScanError> {
        let mut s = Scan {
            geometry,
            mount,
            stamp_ns,
            grid: Vec::new(),
            stride: 0,
            non_finite: 0,
            scratch: Vec::new(),
        };
        s.load(geometry, stamp_ns, power, mount, cfg)?;
        Ok(s)
    }

    /// A scan from a `RangeAzimuthHeader` and its elements.
    pub fn from_message(
        header: &RangeAzimuthHeader,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<Self, ScanError> {
        if header.stream.flags & FLAG_INVALID != 0 {
            return Err(ScanError::FlaggedInvalid);
        }
        let g = ScanGeometry::from_header(header)?;
        Self::from_power(g, header.stream.stamp_ns, power, mount, cfg)
    }

    /// Reload in place from a message (no allocation when the shape is unchanged). On error
    /// the scan is left as it was.
    pub fn load_message(
        &mut self,
        header: &RangeAzimuthHeader,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<(), ScanError> {
        if header.stream.flags & FLAG_INVALID != 0 {
            return Err(ScanError::FlaggedInvalid);
        }
        let g = ScanGeometry::from_header(header)?;
        self.load(g, header.stream.stamp_ns, power, mount, cfg)
    }

    /// Reload in place from linear power. On error the scan is left as it was.
    pub fn load(
        &mut self,
        geometry: ScanGeometry,
        stamp_ns: u64,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<(), ScanError> {
        let (nr, na) = (geometry.n_range, geometry.n_azimuth);
        if power.len() != nr * na {
            return Err(ScanError::Length {
                got: power.len(),
                n_range: nr,
                n_azimuth: na,
            });
        }
        if !(mount.x.is_finite() && mount.y.is_finite() && mount.yaw.is_finite()) {
            return Err(geometry_err("mount", "must be finite"));
        }
        self.geometry = geometry;
        self.mount = mount;
        self.stamp_ns = stamp_ns;
        self.stride = na + 1;
        self.grid.resize((nr + 1) * (na + 1) + GRID_PAD, 0.0);
        // A reloaded scan of another shape leaves old values behind the new cells.
        self.grid[(nr + 1) * (na + 1)..].fill(0.0);
        self.scratch.resize(na.max(self.scratch.len()), 0.0);
        self.non_finite = power.iter().filter(|p| !p.is_finite()).count();

        // The transform per cell, and for LogPower the floor it is measured against.
        let (offset, scale) = match cfg.intensity {
            Intensity::LogPower => {
                let floor = self.noise_floor_db(power, cfg.noise_floor_quantile);
                (floor, 1.0 / cfg.dynamic_range_db as f32)
            }
            _ => (0.0, 1.0),
        };
        let intensity = cfg.intensity;
        let map = |p: f32| -> f32 {
            if !p.is_finite() || p <= 0.0 {
                return 0.0;
            }
            match intensity {
                Intensity::LogPower => ((db(p) - offset) * scale).clamp(0.0, 1.0),
                Intensity::Amplitude => p.sqrt(),
                Intensity::Linear => p,
            }
        };
        let stride = self.stride;
        let grid = &mut self.grid;
        for (row, out) in power.chunks_exact(na).zip(grid.chunks_exact_mut(stride)) {
            for (o, &p) in out.iter_mut().zip(row) {
                *o = map(p);
            }
            out[na] = out[na - 1];
        }
        grid.copy_within((nr - 1) * stride..nr * stride, nr * stride);
        Ok(())
    }

    /// A quantile of the cells' dB values (on a subsample: the floor needs no more).
    fn noise_floor_db(&mut self, power: &[f32], q: f64) -> f32 {
        let every = (power.len() / 8192).max(1);
        self.scratch.clear();
        self.scratch.extend(
            power
                .iter()
                .step_by(every)
                .filter(|p| p.is_finite() && **p > 0.0)
                .map(|&p| db(p)),
        );
        if self.scratch.is_empty() {
            return 0.0;
        }
        let k = ((self.scratch.len() - 1) as f64 * q).round() as usize;
        let (_, v, _) = self.scratch.select_nth_unstable_by(k, f32::total_cmp);
        *v
    }

    pub fn geometry(&self) -> &ScanGeometry {
        &self.geometry
    }
    pub fn mount(&self) -> Se2 {
        self.mount
    }
    pub fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
    /// Input cells that were NaN or infinite (read as the floor).
    pub fn non_finite_cells(&self) -> usize {
        self.non_finite
    }

    /// Normalised value of cell `(r, a)`.
    pub fn value(&self, r: usize, a: usize) -> Option<f32> {
        (r < self.geometry.n_range && a < self.geometry.n_azimuth)
            .then(|| self.grid[r * self.stride + a])
    }

    /// Bilinear interpolation at fractional bins; `None` outside the map.
    pub fn sample_bins(&self, range_bin: f64, azimuth_bin: f64) -> Option<f32> {
        let (lr, la) = (
            (self.geometry.n_range - 1) as f64,
            (self.geometry.n_azimuth - 1) as f64,
        );
        if !(range_bin >= 0.0 && range_bin <= lr && azimuth_bin >= 0.0 && azimuth_bin <= la) {
            return None;
        }
        let (rb, ab) = (range_bin as f32, azimuth_bin as f32);
        let (r0, a0) = (rb as usize, ab as usize);
        Some(bilinear(
            &self.grid,
            self.stride,
            r0 * self.stride + a0,
            rb - r0 as f32,
            ab - a0 as f32,
        ))
    }

    /// Bilinear interpolation at a range and azimuth in the radar frame: linear in range and
    /// in the grid's own coordinate (angle, or sine of it).
    pub fn sample(&self, range_m: f64, azimuth_rad: f64) -> Option<f32> {
        let rb = self.geometry.bin_of_range(range_m)?;
        let ab = self.geometry.bin_of_angle(azimuth_rad)?;
        self.sample_bins(rb, ab)
    }
}

fn db(p: f32) -> f32 {
    10.0 * p.log10()
}

/// Floats of zero padding after a scan's grid: whole-vector reads of its last row stay
/// inside.
pub(super) const GRID_PAD: usize = 48;

/// Bilinear read at cell `cell` (`r0 · stride + a0`) with weights towards the next range
/// row and azimuth column. The caller keeps `r0 ≤ n_r − 1` and `a0 ≤ n_a − 1`, so the four
/// cells exist thanks to the duplicated last row and column.
#[inline(always)]
fn bilinear(grid: &[f32], stride: usize, cell: usize, wr: f32, wa: f32) -> f32 {
    let at = |i: usize| grid.get(i).copied().unwrap_or(0.0);
    let (w0, w1) = (at(cell), at(cell + stride));
    let (w2, w3) = (at(cell + 1), at(cell + stride + 1));
    let lo = w0 + (w1 - w0) * wr;
    let hi = w2 + (w3 - w2) * wr;
    lo + (hi - lo) * wa
}

/// atan2 in f32 with ≤ 2e-6 rad error (a polynomial in the first octant); `std`'s is several
/// times slower and sits on the hot path of uniform-angle grids.
#[inline(always)]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (mn, mx) = if ax < ay { (ax, ay) } else { (ay, ax) };
    if mx == 0.0 {
        return 0.0;
    }
    let a = mn / mx;
    let s = a * a;
    let mut r = ((((-0.011_721_2 * s + 0.052_653_32) * s - 0.116_432_87) * s + 0.193_543_46) * s
        - 0.332_623_47)
        * s
        + 0.999_977_26;
    r *= a;
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = std::f32::consts::PI - r;
    }
    if y < 0.0 {
        -r
    } else {
        r
    }
}
