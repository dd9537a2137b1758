//! The gain λ of eqs. (22)/(52): constant, or adaptive as in the paper's Section VI-B.3
//! ("λ is automatically increased when the error decreases").

/// Gain schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gain {
    /// λ constant.
    Constant(f64),
    /// λ(x) = (λ₀ − λ∞)·exp(−λ'₀·x / (λ₀ − λ∞)) + λ∞, with x = ‖e‖₂ of eq. (19)
    /// (the form of ViSP's vpAdaptiveGain): λ(0) = λ₀, λ(∞) = λ∞, slope −λ'₀ at 0.
    Adaptive {
        /// λ₀ = λ(0).
        at_zero: f64,
        /// λ∞.
        at_infinity: f64,
        /// λ'₀, the magnitude of the slope at 0.
        slope_at_zero: f64,
    },
}

impl Gain {
    /// λ for the error norm `x = ‖e‖₂`.
    #[inline]
    pub fn value(&self, x: f64) -> f64 {
        match *self {
            Gain::Constant(l) => l,
            Gain::Adaptive {
                at_zero,
                at_infinity,
                slope_at_zero,
            } => {
                let span = at_zero - at_infinity;
                if span.abs() < 1e-300 {
                    return at_zero;
                }
                span * (-slope_at_zero * x / span).exp() + at_infinity
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adaptive_gain_hits_its_three_defining_values() {
        let g = Gain::Adaptive {
            at_zero: 4.0,
            at_infinity: 0.4,
            slope_at_zero: 30.0,
        };
        assert!((g.value(0.0) - 4.0).abs() < 1e-15);
        assert!((g.value(1e6) - 0.4).abs() < 1e-15);
        let h = 1e-7;
        let slope = (g.value(h) - g.value(0.0)) / h;
        assert!((slope + 30.0).abs() < 1e-3, "{slope}");
    }
}
