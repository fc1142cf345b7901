//! Which fit of each group a baseline takes, and when commissioning
//! concludes (the parent module's docs: excitation).

use super::instrumental::{Fit, solve};
use super::{Baseline, LearnedParameter, Learner, LearnerDesign, PARAMETERS, Parameter};

/// A fit of one group's G parameters: the estimate and standard error of
/// each free one, None for each held at the datasheet's (None as a whole:
/// no fit).
type GroupFit<const G: usize> = Option<[Option<(f64, f64)>; G]>;

/// The electrical group's fits, preferred first: Rm and kw; Rm with kw
/// held.
type ElectricalFits = [GroupFit<2>; 2];

/// The mechanical group's fits (ε, s₀ − 1, s_λ − 1), preferred first:
/// all three; the load's two scales with J held; J and s₀ with s_λ held;
/// s₀ alone. Where s_λ does not matter ([`Learner::advance_load_matters`])
/// it is always held, and only the last two are tried.
type MechanicalFits = [GroupFit<3>; 4];

/// Where the mechanical group (ε, s₀, s_λ) starts in [`Parameter::ALL`];
/// the electrical group (Rm, kw) comes before it.
const MECHANICAL_FIRST: usize = Parameter::Inertia as usize;

/// Copies a fit of regressors `free` into a group's estimates (a
/// regressor past the group's, the input path's shift, is left out).
fn spread<const P: usize, const G: usize>(fit: Option<Fit<P>>, free: [usize; P]) -> GroupFit<G> {
    let fit = fit?;
    let mut out = [None; G];
    for (k, i) in free.into_iter().enumerate() {
        if let Some(slot) = out.get_mut(i) {
            *slot = Some((fit.theta[k], fit.se[k]));
        }
    }
    Some(out)
}

/// An estimate this many standard errors from the datasheet's value is
/// significant.
const SIGNIFICANT: f64 = 4.0;

/// When the data determine a parameter (module docs: excitation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Determination {
    /// The standard error at which each parameter is determined.
    pub targets: [f64; PARAMETERS],
    /// At the end of commissioning (its longest window, or a change): the
    /// standard error below which an estimate [`SIGNIFICANT`] of its own
    /// standard errors from the datasheet's value is used all the same
    /// (the data show the datasheet to be off by more than the estimate
    /// is). None while commissioning runs.
    significant_within: Option<[f64; PARAMETERS]>,
}

impl Determination {
    /// Its targets alone: for a fit that holds a parameter the data do not
    /// determine (what it holds biases the others by more than their
    /// standard errors say, so their significance means nothing).
    fn strict(&self) -> Self {
        Self {
            significant_within: None,
            ..*self
        }
    }

    /// Whether estimate `(deviation, se)` of parameter `i` is determined.
    fn determines(&self, i: usize, (deviation, se): (f64, f64)) -> bool {
        se <= self.targets[i]
            || self
                .significant_within
                .is_some_and(|within| se <= within[i] && deviation.abs() >= SIGNIFICANT * se)
    }
}

/// A group's fit is used when every free parameter is determined; the
/// group's first parameter is `first` of [`Parameter::ALL`].
fn acceptable<const G: usize>(fit: &GroupFit<G>, det: &Determination, first: usize) -> bool {
    fit.is_some_and(|f| {
        f.iter().any(Option::is_some)
            && f.iter()
                .enumerate()
                .all(|(k, e)| e.is_none_or(|e| det.determines(first + k, e)))
    })
}

/// Whether each group's preferred (first) fit has every free parameter
/// determined: what the data have to show before commissioning concludes.
fn preferred(
    electrical: &ElectricalFits,
    mechanical: &MechanicalFits,
    det: &Determination,
) -> bool {
    acceptable(&electrical[0], det, 0) && acceptable(&mechanical[0], det, MECHANICAL_FIRST)
}

/// What the mechanical fit holds, from the full electrical fit: δkm
/// (regressor 3) and the input path's shift (4). km follows kw:
/// δkm = km δkw / kw, held where the baseline will have it: at the fit's
/// δkw only if that fit is the one used (both its parameters determined,
/// as `conclude` chooses), else at the datasheet's kw. An undetermined δkw
/// held here would move the load and J to make up for the torque km·Ī it
/// wrongly adds (and the change test would see the vehicle's speed
/// changing as a change of the data).
pub(super) fn held_in_mechanical(
    d: &LearnerDesign<'_>,
    electrical: Option<Fit<3>>,
    det: &Determination,
) -> [(usize, f64); 2] {
    let kw_shift = electrical
        .filter(|f| acceptable::<2>(&spread(Some(*f), [0, 1, 2]), det, 0))
        .map_or(0.0, |f| f.theta[1]);
    let km_shift = d.params.km * kw_shift / d.params.kw;
    let path_shift = electrical.map_or(0.0, |f| f.theta[2]);
    [(3, km_shift), (4, path_shift)]
}

impl Learner {
    /// The full electrical fit: δRm, δkw and, if learned, the input
    /// path's shift (else held at 0: also when the input never moved, so
    /// that its regressor is all zeros).
    pub(super) fn electrical_fit(&self, d: &LearnerDesign<'_>) -> Option<Fit<3>> {
        let e = &self.data.electrical;
        d.fit_input_path
            .then(|| solve(e, [0, 1, 2], &[]))
            .flatten()
            .or_else(|| solve(e, [0, 1], &[]).map(|f| f.with_third_held()))
    }

    /// The input path's shift λ_used − λ with its standard error, from the
    /// full electrical fit (None: not learned or no fit).
    pub fn input_path_shift(&self, d: &LearnerDesign<'_>) -> Option<(f64, f64)> {
        let fit = self.electrical_fit(d).filter(|_| d.fit_input_path)?;
        Some((fit.theta[2], fit.se[2])).filter(|(v, se)| v.is_finite() && se.is_finite())
    }

    /// Means of a², I, |ω| and the squares of the load's two parts.
    fn scales(&self) -> [f64; 5] {
        let n = self.data.scale_n.max(1.0);
        self.data.scale_sums.map(|s| s / n)
    }

    /// The advance ratio's share of the load is large enough on these
    /// data that an error of its scale within `datasheet_tolerance` could
    /// hide `resolution` smallest torques; else s_λ is not learned (at a
    /// vehicle held still its regressor is all zeros).
    pub(super) fn advance_load_matters(&self, d: &LearnerDesign<'_>) -> bool {
        let advance_rms = self.scales()[4].sqrt();
        let c = d.config;
        c.datasheet_tolerance * advance_rms > c.resolution * d.min_torque_nm
    }

    /// Both groups' fits (module docs), with `det` what determines a
    /// parameter ([`Self::determination`]).
    fn fits(&self, d: &LearnerDesign<'_>, det: &Determination) -> (ElectricalFits, MechanicalFits) {
        let electrical = self.electrical_fit(d);
        let e = &self.data.electrical;
        let rm_only = d
            .fit_input_path
            .then(|| spread(solve(e, [0, 2], &[]), [0, 2]))
            .flatten()
            .or_else(|| spread(solve(e, [0], &[]), [0]));
        let electrical_fits = [spread(electrical, [0, 1, 2]), rm_only];
        let held = held_in_mechanical(d, electrical, det);
        let m = &self.data.mechanical;
        let mechanical_fits = if self.advance_load_matters(d) {
            [
                spread(solve(m, [0, 1, 2], &held), [0, 1, 2]),
                spread(solve(m, [1, 2], &held), [1, 2]),
                spread(solve(m, [0, 1], &held), [0, 1]),
                spread(solve(m, [1], &held), [1]),
            ]
        } else {
            [
                spread(solve(m, [0, 1], &held), [0, 1]),
                spread(solve(m, [1], &held), [1]),
                None,
                None,
            ]
        };
        (electrical_fits, mechanical_fits)
    }

    /// The standard error at which each parameter is determined (module
    /// docs), in its own unit (relative for J and the load scales): the
    /// smaller of what would hide `resolution` smallest faults and
    /// `precision` of its value (of the load at zero advance ratio, for
    /// the load's scales).
    fn targets(&self, d: &LearnerDesign<'_>) -> [f64; PARAMETERS] {
        let [a2, current, speed, fixed2, advance2] = self.scales();
        let c = d.config;
        let (min_r, min_t) = (
            c.resolution * d.min_resistance_ohm,
            c.resolution * d.min_torque_nm,
        );
        let p = d.params;
        let fixed = fixed2.sqrt();
        [
            min_r.min(c.precision * p.rm),
            // kw moves km with it: its error is a resistance-like one on
            // (17) and a torque km/kw·δkw·I on (18).
            (min_r * current / speed.max(1e-9))
                .min(min_t * p.kw / (p.km * current).max(1e-12))
                .min(c.precision * p.kw),
            // ε and the scales are relative: J ε a_rms and (s − 1) M_rms
            // are the torques they hide.
            (min_t / (p.j * a2.sqrt()).max(1e-12)).min(c.precision),
            (min_t / fixed.max(1e-12)).min(c.precision),
            min_t.min(c.precision * fixed) / advance2.sqrt().max(1e-12),
        ]
    }

    /// What determines a parameter now: its target standard error, and at
    /// the end of commissioning ([`Self::changed`], or `max_window_s` of
    /// data) also a significant estimate within a tenth of
    /// `datasheet_tolerance`.
    pub(super) fn determination(&self, d: &LearnerDesign<'_>) -> Determination {
        let c = d.config;
        let ending = self.changed || self.data.elapsed_s >= c.max_window_s;
        Determination {
            targets: self.targets(d),
            significant_within: ending.then(|| {
                Parameter::ALL.map(|p| {
                    // The datasheet's value in deviation units (x/x is 1 exactly).
                    let value = p.datasheet(d.params) / p.deviation_unit(d.params);
                    0.1 * c.datasheet_tolerance * value
                })
            }),
        }
    }

    /// Progress of commissioning in [0, 1] at the last check.
    pub fn progress(&self) -> f64 {
        self.progress
    }

    /// Every [`super::CHECK_EVERY_BLOCKS`] blocks (and at once after a
    /// change): the progress, and the baseline if commissioning concludes
    /// now.
    pub fn check(&mut self, d: &LearnerDesign<'_>, t_ns: i64) -> Option<Baseline> {
        self.unchecked_blocks += 1;
        if self.unchecked_blocks < super::CHECK_EVERY_BLOCKS && !self.changed {
            return None;
        }
        self.unchecked_blocks = 0;
        let det = self.determination(d);
        let (electrical, mechanical) = self.fits(d, &det);
        self.progress = self.measure_progress(d, &electrical[0], &mechanical[0], &det.targets);
        let baseline = self.conclude(d, t_ns, &electrical, &mechanical, &det)?;
        // Cut short: a change came before every parameter that matters was
        // determined, and before the longest window would have ended it.
        self.cut_short = self.changed
            && self.data.elapsed_s < d.config.max_window_s
            && !preferred(&electrical, &mechanical, &det);
        Some(baseline)
    }

    /// Progress of commissioning in [0, 1], from each group's preferred
    /// fit and the parameters' target standard errors.
    fn measure_progress(
        &self,
        d: &LearnerDesign<'_>,
        electrical: &GroupFit<2>,
        mechanical: &GroupFit<3>,
        targets: &[f64; PARAMETERS],
    ) -> f64 {
        let c = d.config;
        if self.data.elapsed_s >= c.max_window_s {
            return 1.0;
        }
        let group = |fit: Option<&[Option<(f64, f64)>]>, targets: &[f64]| {
            fit.map_or(0.0, |f| {
                f.iter()
                    .zip(targets)
                    .filter_map(|(e, t)| e.map(|(_, se)| (t / se).powi(2).min(1.0)))
                    .fold(1.0, f64::min)
            })
        };
        let m = MECHANICAL_FIRST;
        let data = group(electrical.as_ref().map(|f| &f[..]), &targets[..m])
            .min(group(mechanical.as_ref().map(|f| &f[..]), &targets[m..]));
        (self.data.elapsed_s / c.min_window_s.max(1e-9))
            .min(1.0)
            .min(data)
    }

    /// The baseline if commissioning concludes now (module docs), at sample
    /// time `t_ns`, from the groups' fits and the targets. After a change
    /// ([`Self::changed`]) it concludes at once, on the data before it.
    fn conclude(
        &self,
        d: &LearnerDesign<'_>,
        t_ns: i64,
        electrical: &ElectricalFits,
        mechanical: &MechanicalFits,
        det: &Determination,
    ) -> Option<Baseline> {
        let c = d.config;
        if !self.changed {
            if self.data.elapsed_s < c.min_window_s {
                return None;
            }
            if !preferred(electrical, mechanical, det) && self.data.elapsed_s < c.max_window_s {
                return None;
            }
        }
        // Each group: its first fit whose free parameters are determined
        // (a significant estimate counts in its full fit only).
        let strict = det.strict();
        let judge = |k: usize| if k == 0 { det } else { &strict };
        let [rm, kw] = (electrical.iter().enumerate())
            .find(|(k, f)| acceptable(f, judge(*k), 0))
            .and_then(|(_, f)| *f)
            .unwrap_or([None; 2]);
        let [j, fixed, advance] = (mechanical.iter().enumerate())
            .find(|(k, f)| acceptable(f, judge(*k), MECHANICAL_FIRST))
            .and_then(|(_, f)| *f)
            .unwrap_or([None; 3]);
        let chosen = [rm, kw, j, fixed, advance];
        let p = d.params;
        let parameters = Parameter::ALL.map(|parameter| {
            let datasheet = parameter.datasheet(p);
            let (learned, std_error, determined) = match chosen[parameter as usize] {
                Some((shift, se)) => {
                    let unit = parameter.deviation_unit(p);
                    (datasheet + shift * unit, se * unit, true)
                }
                None => (datasheet, f64::INFINITY, false),
            };
            let beyond =
                determined && ((learned - datasheet) / datasheet).abs() > c.datasheet_tolerance;
            LearnedParameter {
                parameter,
                datasheet,
                learned,
                std_error,
                determined,
                beyond_tolerance: beyond,
                drift: 0.0,
                drift_std_error: f64::INFINITY,
            }
        });
        let mut baseline = Baseline::from_parameters(*p, parameters, t_ns, self.data.elapsed_s);
        baseline.ended_by_change = self.changed;
        Some(baseline)
    }

    /// The drift of each parameter relative to the model the learner runs
    /// on (the commissioned one), in the parameter's unit, with standard
    /// errors (None until a fit has it): from its group's first fit that
    /// has it free.
    pub fn drift(&self, d: &LearnerDesign<'_>) -> [Option<(f64, f64)>; PARAMETERS] {
        let (electrical, mechanical) = self.fits(d, &self.determination(d));
        let estimates: [Option<(f64, f64)>; PARAMETERS] = std::array::from_fn(|i| {
            if i < MECHANICAL_FIRST {
                electrical.iter().flatten().find_map(|f| f[i])
            } else {
                let k = i - MECHANICAL_FIRST;
                mechanical.iter().flatten().find_map(|f| f[k])
            }
        });
        let p = d.params;
        Parameter::ALL.map(|parameter| {
            let unit = parameter.deviation_unit(p);
            estimates[parameter as usize]
                .filter(|(v, se)| v.is_finite() && se.is_finite())
                .map(|(v, se)| (v * unit, se * unit))
        })
    }
}
