//! What the scoring kernels read and write: the previous scan's ROI samples, one candidate
//! yaw's rotation terms, a candidate's correlation sums, and the current scan as the hot loop
//! sees it. The search builds them; `kernel.rs` (portable), `kernel/simd.rs` (AVX2, AVX-512)
//! and the reference scorer use them.

use super::scan::{AzimuthGrid, Scan};

/// ROI samples of the previous scan: positions in its radar frame and values.
#[derive(Debug, Clone, Default)]
pub(super) struct Samples {
    /// Ground-plane position in the previous radar frame.
    pub(super) px: Vec<f32>,
    pub(super) py: Vec<f32>,
    /// Height² above or below the radar (0 in the plane).
    pub(super) h2: Vec<f32>,
    pub(super) val: Vec<f32>,
}

/// Rotation terms of one candidate yaw (the points turn by −θ).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Rot {
    pub(super) theta: f64,
    pub(super) cos: f64,
    pub(super) sin: f64,
    /// θ in azimuth bins of a uniform-angle grid.
    pub(super) shift_bins: f64,
}

/// Running sums of one candidate's Pearson correlation.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Acc {
    pub(super) n: u32,
    pub(super) sx: f64,
    pub(super) sxx: f64,
    pub(super) sy: f64,
    pub(super) syy: f64,
    pub(super) sxy: f64,
}

impl Acc {
    /// −∞ without enough overlap; 0 when either side is constant (no evidence either way).
    pub(super) fn pearson_f64(&self, min_n: u32) -> f64 {
        if self.n < min_n.max(2) {
            return f64::NEG_INFINITY;
        }
        let n = self.n as f64;
        let vx = n * self.sxx - self.sx * self.sx;
        let vy = n * self.syy - self.sy * self.sy;
        let tiny = 1e-12 * n * n;
        if !(vx > tiny && vy > tiny) {
            return 0.0;
        }
        let r = (n * self.sxy - self.sx * self.sy) / (vx * vy).sqrt();
        if r.is_finite() {
            r.clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
}

/// The current scan as the hot loop reads it.
#[derive(Clone, Copy)]
pub(super) struct View<'a> {
    pub(super) grid: &'a [f32],
    pub(super) stride: usize,
    pub(super) inv_range_bin: f64,
    pub(super) max_rb: f64,
    pub(super) max_ab: f64,
    pub(super) sine: bool,
    pub(super) first: f64,
    pub(super) inv_step: f64,
}

impl<'a> View<'a> {
    pub(super) fn new(s: &'a Scan) -> Self {
        let g = &s.geometry;
        let (sine, first, step) = match g.azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => (false, first_rad, step_rad),
            AzimuthGrid::UniformSine { first, step } => (true, first, step),
        };
        View {
            grid: &s.grid,
            stride: s.stride,
            inv_range_bin: 1.0 / g.range_bin_m,
            max_rb: (g.n_range - 1) as f64,
            max_ab: (g.n_azimuth - 1) as f64,
            sine,
            first,
            inv_step: 1.0 / step,
        }
    }
}
