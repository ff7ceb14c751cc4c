//! Tapering windows for the range, Doppler and angle FFTs.

use serde::{Deserialize, Serialize};

/// A window applied before an FFT to trade main-lobe width for side-lobe level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Window {
    /// Rectangular: narrowest main lobe, -13 dB side lobes.
    None,
    /// -31 dB side lobes, 1.5 bins noise bandwidth.
    #[default]
    Hann,
    /// -43 dB first side lobe, slower roll-off than Hann.
    Hamming,
    /// -58 dB side lobes, widest main lobe of the four.
    Blackman,
}

impl Window {
    /// `n` periodic (DFT-even) coefficients scaled to unit mean, so a tone's peak amplitude
    /// is the same whatever the window (coherent gain 1).
    pub fn coefficients(self, n: usize) -> Vec<f32> {
        let mut w: Vec<f64> = (0..n)
            .map(|i| {
                let x = std::f64::consts::TAU * i as f64 / n.max(1) as f64;
                match self {
                    Window::None => 1.0,
                    Window::Hann => 0.5 - 0.5 * x.cos(),
                    Window::Hamming => 0.54 - 0.46 * x.cos(),
                    Window::Blackman => 0.42 - 0.5 * x.cos() + 0.08 * (2.0 * x).cos(),
                }
            })
            .collect();
        let mean = w.iter().sum::<f64>() / n.max(1) as f64;
        if mean > 0.0 {
            w.iter_mut().for_each(|v| *v /= mean);
        }
        w.into_iter().map(|v| v as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_have_unit_mean_and_the_textbook_shape() {
        for w in [
            Window::None,
            Window::Hann,
            Window::Hamming,
            Window::Blackman,
        ] {
            let c = w.coefficients(64);
            let mean = c.iter().sum::<f32>() / 64.0;
            assert!((mean - 1.0).abs() < 1e-5, "{w:?}");
        }
        let hann = Window::Hann.coefficients(8);
        assert!(hann[0].abs() < 1e-7);
        assert!((hann[4] - 2.0).abs() < 1e-6); // peak 1.0 over mean 0.5
    }
}
