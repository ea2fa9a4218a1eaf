//! Adam on the host for the field vectors (the paper's PGD optimiser: Adam, learning rate 0.05), with the L-inf
//! projection onto `[-eps, eps]` after every step. One state per field; a field takes a step only in the batches
//! that gave it a gradient, so fields of bins without objects in a batch stay where they are.

use vfield_geom::VectorField;

/// Adam's hyper-parameters (PyTorch's defaults besides the learning rate).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator term.
    pub epsilon: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 0.05, beta1: 0.9, beta2: 0.999, epsilon: 1e-8 }
    }
}

/// The state of one field's optimiser: moments in f64 and the number of steps taken.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamState {
    /// First moments, 3 per root.
    pub m: Vec<f64>,
    /// Second moments.
    pub v: Vec<f64>,
    /// Steps taken.
    pub steps: u64,
}

impl AdamState {
    /// A fresh state for `roots` vectors.
    #[must_use]
    pub fn new(roots: usize) -> Self {
        Self { m: vec![0.0; 3 * roots], v: vec![0.0; 3 * roots], steps: 0 }
    }

    /// One step on `field` against `grad` (3 per root, f64), then the projection `|v|_inf <= eps`. Descent: the
    /// loss goes down.
    pub fn step(&mut self, cfg: &AdamConfig, field: &mut VectorField, grad: &[f64], eps: f64) {
        self.steps += 1;
        let t = self.steps as i32;
        let (b1t, b2t) = (1.0 - cfg.beta1.powi(t), 1.0 - cfg.beta2.powi(t));
        for (k, v) in field.vectors.iter_mut().flat_map(|v| v.iter_mut()).enumerate() {
            let g = grad.get(k).copied().unwrap_or(0.0);
            self.m[k] = cfg.beta1 * self.m[k] + (1.0 - cfg.beta1) * g;
            self.v[k] = cfg.beta2 * self.v[k] + (1.0 - cfg.beta2) * g * g;
            let update = cfg.lr * (self.m[k] / b1t) / ((self.v[k] / b2t).sqrt() + cfg.epsilon);
            *v = (f64::from(*v) - update).clamp(-eps, eps) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_the_learning_rate_and_projects() {
        // Adam's first step is lr * sign(g) (m / sqrt(v) = g / |g| after bias correction).
        let mut f = VectorField { vectors: vec![[0.0, 0.0, 0.29]] };
        let mut s = AdamState::new(1);
        let cfg = AdamConfig::default();
        s.step(&cfg, &mut f, &[2.0, -1e-3, -1.0], 0.3);
        assert!((f.vectors[0][0] + 0.05).abs() < 1e-6);
        assert!((f.vectors[0][1] - 0.05).abs() < 1e-6);
        assert!((f.vectors[0][2] - 0.3).abs() < 1e-6, "projected onto eps: {:?}", f.vectors[0]);
        assert_eq!(s.steps, 1);
        // Minimises a quadratic: v -> 0.1 from 0 under (v - 0.1)^2.
        let mut f = VectorField { vectors: vec![[0.0; 3]] };
        let mut s = AdamState::new(1);
        for _ in 0..300 {
            let g: Vec<f64> = f.vectors[0].iter().map(|&v| 2.0 * (f64::from(v) - 0.1)).collect();
            s.step(&AdamConfig { lr: 0.01, ..cfg }, &mut f, &g, 0.3);
        }
        assert!(f.vectors[0].iter().all(|v| (v - 0.1).abs() < 1e-2), "{:?}", f.vectors[0]);
    }
}
