//! [`Signal`]: the time signals of a run, the control input and the
//! vehicle speed.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// A time signal: the control input u(t), V, or the vehicle speed η(t), m/s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum Signal {
    /// A constant.
    Constant {
        /// The value.
        value: f64,
    },
    /// `before` until `at_s`, `after` from then on.
    Step {
        /// Value before.
        before: f64,
        /// Value after.
        after: f64,
        /// Switching time, s.
        at_s: f64,
    },
    /// Linear from `from` at `start_s` to `to` at `end_s`, constant outside.
    Ramp {
        /// Start value.
        from: f64,
        /// End value.
        to: f64,
        /// Start, s.
        start_s: f64,
        /// End, s.
        end_s: f64,
    },
    /// The sum of several signals.
    Sum {
        /// The parts.
        parts: Vec<Signal>,
    },
    /// offset + Σ amplitude·sin(2π f t + phase).
    Sines {
        /// Constant part.
        offset: f64,
        /// (amplitude, frequency in Hz, phase in rad) terms.
        terms: Vec<(f64, f64, f64)>,
    },
    /// A seeded random walk: a knot every `interval_s`, each `step_std`·N(0,1)
    /// from the previous one, kept within [min, max], linear in between.
    RandomWalk {
        /// Value at t = 0.
        start: f64,
        /// Standard deviation of one step.
        step_std: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
        /// Knot spacing, s.
        interval_s: f64,
        /// Knots, filled by [`Signal::realise`] (empty in a file).
        #[serde(skip)]
        knots: std::sync::Arc<Vec<f64>>,
    },
}

impl Signal {
    /// A constant signal.
    pub fn constant(value: f64) -> Self {
        Signal::Constant { value }
    }

    /// The paper's input u(t) = 5 + sin t, V.
    pub fn paper_input() -> Self {
        Signal::Sines {
            offset: 5.0,
            terms: vec![(1.0, 1.0 / std::f64::consts::TAU, 0.0)],
        }
    }

    /// Draws a random walk's knots for `duration_s` from `seed`; other
    /// signals are returned unchanged.
    pub fn realise(&self, duration_s: f64, seed: u64) -> Self {
        match self {
            Signal::RandomWalk {
                start,
                step_std,
                min,
                max,
                interval_s,
                ..
            } => {
                let n = (duration_s / interval_s).ceil().max(0.0) as usize + 2;
                let mut rng = StdRng::seed_from_u64(seed);
                let step = Normal::new(0.0, step_std.abs()).ok();
                let mut v = start.clamp(*min, *max);
                let mut knots = Vec::with_capacity(n);
                for _ in 0..n {
                    knots.push(v);
                    if let Some(d) = step {
                        v = (v + d.sample(&mut rng)).clamp(*min, *max);
                    }
                }
                Signal::RandomWalk {
                    start: *start,
                    step_std: *step_std,
                    min: *min,
                    max: *max,
                    interval_s: *interval_s,
                    knots: std::sync::Arc::new(knots),
                }
            }
            Signal::Sum { parts } => Signal::Sum {
                parts: parts
                    .iter()
                    .enumerate()
                    .map(|(i, p)| p.realise(duration_s, seed.wrapping_add(i as u64 * 7919)))
                    .collect(),
            },
            other => other.clone(),
        }
    }

    /// Value at t.
    pub fn at(&self, t_s: f64) -> f64 {
        match self {
            Signal::Constant { value } => *value,
            Signal::Step {
                before,
                after,
                at_s,
            } => {
                if t_s < *at_s {
                    *before
                } else {
                    *after
                }
            }
            Signal::Ramp {
                from,
                to,
                start_s,
                end_s,
            } => {
                let x = ((t_s - start_s) / (end_s - start_s)).clamp(0.0, 1.0);
                from + (to - from) * x
            }
            Signal::Sum { parts } => parts.iter().map(|p| p.at(t_s)).sum(),
            Signal::Sines { offset, terms } => {
                offset
                    + terms
                        .iter()
                        .map(|&(a, f, ph)| a * (std::f64::consts::TAU * f * t_s + ph).sin())
                        .sum::<f64>()
            }
            Signal::RandomWalk {
                start,
                interval_s,
                knots,
                ..
            } => {
                if knots.is_empty() {
                    return *start;
                }
                let x = (t_s / interval_s).max(0.0);
                let i = (x.floor() as usize).min(knots.len() - 1);
                let j = (i + 1).min(knots.len() - 1);
                let frac = (x - i as f64).clamp(0.0, 1.0);
                knots[i] + (knots[j] - knots[i]) * frac
            }
        }
    }
}
