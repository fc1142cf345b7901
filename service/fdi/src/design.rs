//! Reduced-order model synthesis, Sections 2–4 of the paper, for any system
//! in the form (1) with H = I:
//!
//! ```text
//! x' = F x + G u + C Ψ(x, u) + Σₐ Dₐ dₐ + L ρ          (1)
//! y  = x + Σₛ D_s,s d_s,s
//! ```
//!
//! With H = I the smallest reduced model has dimension one, F* = 0 and H* = 1,
//! so the model (2) becomes (7):
//!
//! ```text
//! x*' = G* u + J* y + D* d + Ψ*(y, u),    y* = x* + D*s d_s        (7)
//! ```
//!
//! with R* = Φ = N L⁰, J* = Φ F, G* = Φ G, C* = Φ C, D* = Φ D, D*s = R* D_s.
//! L⁰ is the maximal-rank left annihilator of the columns the model must not
//! see (the disturbance L and the decoupled faults, (5)–(6)). A sensor fault
//! is decoupled through (11): J* = M₁ D⁰_s1, solvable iff (12) holds.

use nalgebra::{DMatrix, DVector, RowDVector};

/// Default relative rank tolerance for the SVDs: a singular value below
/// `RANK_TOLERANCE × σ_max` counts as zero.
pub const RANK_TOLERANCE: f64 = 1e-9;

/// One fault direction: a column of D (actuator) or D_s (sensor).
#[derive(Debug, Clone, PartialEq)]
pub struct FaultColumn {
    /// Human-readable name used in error messages.
    pub name: &'static str,
    /// The column, length n.
    pub column: DVector<f64>,
}

impl FaultColumn {
    /// A fault column from its entries.
    pub fn new(name: &'static str, entries: &[f64]) -> Self {
        Self {
            name,
            column: DVector::from_column_slice(entries),
        }
    }
}

/// One term `c · φ(a·x, u)` of CΨ: its column `c` of C and its row `a` (A_i).
#[derive(Debug, Clone, PartialEq)]
pub struct NonlinearChannel {
    /// Name used in error messages.
    pub name: &'static str,
    /// Column of C, length n.
    pub c: DVector<f64>,
    /// Row A_i as a vector, length n: the function depends on A_i x only.
    pub a: DVector<f64>,
}

/// A system in the form (1) with H = I.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearSystem {
    /// State matrix F, n × n.
    pub f: DMatrix<f64>,
    /// Input matrix G, n × m.
    pub g: DMatrix<f64>,
    /// The nonlinear channels of CΨ.
    pub nonlinear: Vec<NonlinearChannel>,
    /// Disturbance matrix L, n × p (p may be 0).
    pub disturbance: DMatrix<f64>,
    /// Actuator fault columns D₁, D₂, …
    pub actuator_faults: Vec<FaultColumn>,
    /// Sensor fault columns D_s1, D_s2, …
    pub sensor_faults: Vec<FaultColumn>,
}

/// A fault of the system, by index into its actuator or sensor list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultRef {
    /// Index into [`LinearSystem::actuator_faults`].
    Actuator(usize),
    /// Index into [`LinearSystem::sensor_faults`].
    Sensor(usize),
}

/// Why a reduced-order model cannot be built.
#[derive(Debug, Clone, PartialEq)]
pub enum DesignError {
    /// The columns to decouple span the whole state space: L⁰ of (5) does not exist.
    NoAnnihilator {
        /// Names of the faults that were to be decoupled.
        decoupled: Vec<&'static str>,
    },
    /// Condition (12) fails: no M₁ solves (11), the sensor fault cannot be decoupled.
    ConditionTwelveFails {
        /// Names of the faults that were to be decoupled.
        decoupled: Vec<&'static str>,
        /// rank of the stacked matrix of (12).
        rank_stacked: usize,
        /// rank(D⁰_s1) + rank(L⁰_s F).
        rank_sum: usize,
    },
    /// A decoupled sensor's output enters a nonlinear term the model keeps.
    NonlinearTermSeesSensor {
        /// The sensor fault.
        sensor: &'static str,
        /// The nonlinear channel.
        channel: &'static str,
    },
    /// A fault index out of range.
    UnknownFault(FaultRef),
    /// Matrix sizes do not agree.
    Shape(String),
}

impl std::fmt::Display for DesignError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DesignError::NoAnnihilator { decoupled } => write!(
                f,
                "cannot decouple {}: their columns span the state space, no left annihilator L0 exists (5)",
                decoupled.join(" and ")
            ),
            DesignError::ConditionTwelveFails {
                decoupled,
                rank_stacked,
                rank_sum,
            } => write!(
                f,
                "cannot decouple {}: condition (12) fails (rank of the stacked matrix {rank_stacked} is not below {rank_sum})",
                decoupled.join(" and ")
            ),
            DesignError::NonlinearTermSeesSensor { sensor, channel } => write!(
                f,
                "cannot decouple {sensor}: the nonlinear term {channel} depends on that sensor's output"
            ),
            DesignError::UnknownFault(r) => write!(f, "no such fault {r:?}"),
            DesignError::Shape(s) => write!(f, "shape mismatch: {s}"),
        }
    }
}

impl std::error::Error for DesignError {}

/// What [`LinearSystem::reduced_model`] annihilates: the fault columns of
/// L₁ in (5).
struct Annihilated<'a> {
    /// The decoupled faults' names, for errors.
    names: Vec<&'static str>,
    /// The decoupled sensor faults, by index.
    decoupled_sensors: Vec<usize>,
    /// The fault columns that go into L₁.
    columns: Vec<&'a DVector<f64>>,
}

/// A one-dimensional reduced-order model (7) or (13), with everything the
/// observers and the syndrome matrix need.
#[derive(Debug, Clone, PartialEq)]
pub struct ReducedModel {
    /// The faults this model was built to be insensitive to.
    pub decoupled: Vec<FaultRef>,
    /// R* = Φ (1 × n): the model's output is y* = R* y.
    pub r_star: RowDVector<f64>,
    /// J* = Φ F (1 × n).
    pub j_star: RowDVector<f64>,
    /// G* = Φ G (1 × m).
    pub g_star: RowDVector<f64>,
    /// C* = Φ C, one entry per nonlinear channel.
    pub c_star: Vec<f64>,
    /// D* = Φ Dₐ for every actuator fault.
    pub d_star: Vec<f64>,
    /// D*s = R* D_s for every sensor fault.
    pub d_star_s: Vec<f64>,
    /// J* D_s for every sensor fault (enters (14)).
    pub j_star_d_s: Vec<f64>,
    /// M₁ of (11), when a sensor fault was decoupled.
    pub m1: Option<RowDVector<f64>>,
    /// Whether the residual of this model responds to each actuator fault.
    pub sensitive_actuator: Vec<bool>,
    /// Whether the residual of this model responds to each sensor fault.
    pub sensitive_sensor: Vec<bool>,
}

/// Left annihilator of maximal rank: the rows of the returned matrix span
/// {x : xᵀ M = 0}. Computed from the SVD of M padded to at least n columns,
/// so U is square: its columns for zero singular values span the left null
/// space. A matrix with no columns (or all zeros) has the identity as its
/// annihilator.
pub fn left_annihilator(m: &DMatrix<f64>, tolerance: f64) -> DMatrix<f64> {
    let n = m.nrows();
    let cols = m.ncols().max(n);
    let mut padded = DMatrix::zeros(n, cols);
    padded.view_mut((0, 0), (n, m.ncols())).copy_from(m);
    let svd = padded.svd(true, false);
    let u = svd.u.expect("SVD was asked for U");
    let sigma_max = svd.singular_values.max();
    let threshold = tolerance * sigma_max.max(f64::MIN_POSITIVE);
    let null: Vec<usize> = (0..n)
        .filter(|&i| sigma_max == 0.0 || svd.singular_values[i] <= threshold)
        .collect();
    let mut rows = DMatrix::zeros(null.len(), n);
    for (r, &i) in null.iter().enumerate() {
        rows.row_mut(r).copy_from(&u.column(i).transpose());
    }
    rows
}

/// Numerical rank with the relative tolerance.
pub fn rank(m: &DMatrix<f64>, tolerance: f64) -> usize {
    if m.nrows() == 0 || m.ncols() == 0 {
        return 0;
    }
    let sv = m.clone().svd(false, false).singular_values;
    let max = sv.max();
    if max == 0.0 {
        return 0;
    }
    sv.iter().filter(|&&s| s > tolerance * max).count()
}

/// The factor that makes a row's entry of largest magnitude +1, so that the
/// SVD's arbitrary sign and scale are reproducible (R* = (0 1), not (0 −1)).
fn normalising_scale(row: &RowDVector<f64>) -> f64 {
    let pivot = row.iter().fold(
        0.0f64,
        |best, &v| if v.abs() > best.abs() { v } else { best },
    );
    1.0 / pivot
}

fn hstack(n: usize, columns: &[&DVector<f64>], base: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(n, base.ncols() + columns.len());
    m.view_mut((0, 0), (n, base.ncols())).copy_from(base);
    for (k, c) in columns.iter().enumerate() {
        m.column_mut(base.ncols() + k).copy_from(c);
    }
    m
}

fn vstack(top: &DMatrix<f64>, bottom: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(top.nrows() + bottom.nrows(), top.ncols());
    m.view_mut((0, 0), top.shape()).copy_from(top);
    m.view_mut((top.nrows(), 0), bottom.shape())
        .copy_from(bottom);
    m
}

impl LinearSystem {
    /// State dimension n.
    pub fn n(&self) -> usize {
        self.f.nrows()
    }

    fn check_shapes(&self) -> Result<(), DesignError> {
        let n = self.n();
        if self.f.ncols() != n || self.g.nrows() != n || self.disturbance.nrows() != n {
            return Err(DesignError::Shape("F, G and L must have n rows".into()));
        }
        let bad_col = self
            .actuator_faults
            .iter()
            .chain(&self.sensor_faults)
            .any(|c| c.column.len() != n)
            || self
                .nonlinear
                .iter()
                .any(|c| c.c.len() != n || c.a.len() != n);
        if bad_col {
            return Err(DesignError::Shape(
                "fault and nonlinear columns must have n entries".into(),
            ));
        }
        Ok(())
    }

    fn fault(&self, r: FaultRef) -> Result<&FaultColumn, DesignError> {
        match r {
            FaultRef::Actuator(i) => self.actuator_faults.get(i),
            FaultRef::Sensor(i) => self.sensor_faults.get(i),
        }
        .ok_or(DesignError::UnknownFault(r))
    }

    /// Builds a one-dimensional reduced-order model whose residual is
    /// insensitive to the faults in `decoupled` (and to the disturbance).
    ///
    /// `estimate_sensor` additionally imposes R* D_s = 0 for that sensor
    /// fault, the condition of Section 3.2 for a sliding mode observer that
    /// estimates it (the model stays sensitive to it through J* D_s).
    ///
    /// Actuator faults go into L₁ = (L Dₐ…) of (5). A decoupled sensor fault
    /// goes into L_s = (L D_s) (so that R* D_s = 0) and, through (11)–(12),
    /// into J* = M₁ D⁰_s1 (so that J* D_s = 0).
    pub fn reduced_model(
        &self,
        decoupled: &[FaultRef],
        estimate_sensor: Option<usize>,
        tolerance: f64,
    ) -> Result<ReducedModel, DesignError> {
        self.check_shapes()?;
        let n = self.n();
        let Annihilated {
            names,
            decoupled_sensors,
            columns: annihilated,
        } = self.annihilated(decoupled, estimate_sensor)?;
        // (5): L₁ = (L D…), L₁⁰ L₁ = 0.
        let l1 = hstack(n, &annihilated, &self.disturbance);
        let l1_0 = left_annihilator(&l1, tolerance);
        if l1_0.nrows() == 0 {
            return Err(DesignError::NoAnnihilator { decoupled: names });
        }

        let (phi, m1) = if decoupled_sensors.is_empty() {
            // (6): Φ = N₁ L₁⁰; N₁ picks the first basis row.
            (l1_0.row(0).into_owned(), None)
        } else {
            let (phi, m1) =
                self.sensor_decoupled_row(&l1_0, &decoupled_sensors, &names, tolerance)?;
            (phi, Some(m1))
        };
        let scale = normalising_scale(&phi);
        let phi = &phi * scale;
        let m1 = m1.map(|m| m * scale);

        let j_star = &phi * &self.f;
        let g_star = &phi * &self.g;
        let c_star: Vec<f64> = self
            .nonlinear
            .iter()
            .map(|ch| phi.dot(&ch.c.transpose()))
            .collect();
        let d_star: Vec<f64> = self
            .actuator_faults
            .iter()
            .map(|d| phi.dot(&d.column.transpose()))
            .collect();
        let d_star_s: Vec<f64> = self
            .sensor_faults
            .iter()
            .map(|d| phi.dot(&d.column.transpose()))
            .collect();
        let j_star_d_s: Vec<f64> = self
            .sensor_faults
            .iter()
            .map(|d| j_star.dot(&d.column.transpose()))
            .collect();
        let zero = |v: f64, reference: f64| structural_zero(v, tolerance * reference.max(1.0));
        let f_scale = self.f.abs().max();
        let sensitive_actuator = d_star.iter().map(|&v| !zero(v, 1.0)).collect();
        let sensitive_sensor: Vec<bool> = (0..self.sensor_faults.len())
            .map(|s| {
                let through_nonlinear = self.nonlinear_term_seeing(s, &c_star, tolerance);
                !zero(d_star_s[s], 1.0)
                    || !zero(j_star_d_s[s], f_scale)
                    || through_nonlinear.is_some()
            })
            .collect();
        self.check_nonlinear_terms_blind(&decoupled_sensors, &c_star, tolerance)?;
        Ok(ReducedModel {
            decoupled: decoupled.to_vec(),
            r_star: phi,
            j_star,
            g_star,
            c_star,
            d_star,
            d_star_s,
            j_star_d_s,
            m1,
            sensitive_actuator,
            sensitive_sensor,
        })
    }

    /// The fault columns a model's Φ must annihilate: those `decoupled`
    /// and, for SO3's model, `estimate_sensor`'s (R* D_s = 0); with the
    /// decoupled faults' names and the decoupled sensors.
    fn annihilated(
        &self,
        decoupled: &[FaultRef],
        estimate_sensor: Option<usize>,
    ) -> Result<Annihilated<'_>, DesignError> {
        let names: Vec<&'static str> = decoupled
            .iter()
            .map(|&r| self.fault(r).map(|f| f.name))
            .collect::<Result<_, _>>()?;
        let decoupled_sensors: Vec<usize> = decoupled
            .iter()
            .filter_map(|r| match r {
                FaultRef::Sensor(i) => Some(*i),
                FaultRef::Actuator(_) => None,
            })
            .collect();
        let mut columns: Vec<&DVector<f64>> = decoupled
            .iter()
            .map(|&r| self.fault(r).map(|f| &f.column))
            .collect::<Result<_, _>>()?;
        if let Some(s) = estimate_sensor {
            columns.push(&self.fault(FaultRef::Sensor(s))?.column);
        }
        Ok(Annihilated {
            names,
            decoupled_sensors,
            columns,
        })
    }

    /// Φ of a model decoupled from the sensor faults `decoupled_sensors`
    /// as well, and its M₁: (11), (M₁  −N_s) (D⁰_s1 ; L_s⁰ F) = 0, solvable
    /// iff (12); Φ = N_s L₁⁰.
    fn sensor_decoupled_row(
        &self,
        l1_0: &DMatrix<f64>,
        decoupled_sensors: &[usize],
        names: &[&'static str],
        tolerance: f64,
    ) -> Result<(RowDVector<f64>, RowDVector<f64>), DesignError> {
        let n = self.n();
        let cols: Vec<&DVector<f64>> = decoupled_sensors
            .iter()
            .map(|&s| &self.sensor_faults[s].column)
            .collect();
        let ds1 = hstack(n, &cols, &DMatrix::zeros(n, 0));
        let ds1_0 = left_annihilator(&ds1, tolerance);
        let l_f = l1_0 * &self.f;
        let stacked = vstack(&ds1_0, &l_f);
        let rank_stacked = rank(&stacked, tolerance);
        let rank_sum = rank(&ds1_0, tolerance) + rank(&l_f, tolerance);
        if rank_stacked >= rank_sum {
            return Err(DesignError::ConditionTwelveFails {
                decoupled: names.to_vec(),
                rank_stacked,
                rank_sum,
            });
        }
        let solutions = left_annihilator(&stacked, tolerance);
        let k = ds1_0.nrows();
        // Any solution with N_s ≠ 0 gives a model; (12) guarantees one.
        let row = (0..solutions.nrows())
            .map(|r| solutions.row(r))
            .find(|row| row.columns(k, l1_0.nrows()).norm() > tolerance)
            .ok_or_else(|| DesignError::ConditionTwelveFails {
                decoupled: names.to_vec(),
                rank_stacked,
                rank_sum,
            })?;
        let m1 = row.columns(0, k).into_owned();
        let n_s = -row.columns(k, l1_0.nrows()).into_owned();
        Ok((n_s * l1_0, m1))
    }

    /// The first nonlinear term a model with `c_star` keeps (C*_k not a
    /// structural zero) whose argument A_k x moves with sensor fault `s`.
    fn nonlinear_term_seeing(
        &self,
        s: usize,
        c_star: &[f64],
        tolerance: f64,
    ) -> Option<&NonlinearChannel> {
        let column = &self.sensor_faults[s].column;
        self.nonlinear
            .iter()
            .zip(c_star)
            .find(|(ch, c)| {
                !structural_zero(**c, tolerance) && !structural_zero(ch.a.dot(column), tolerance)
            })
            .map(|(ch, _)| ch)
    }

    /// A model decoupled from a sensor fault must not see it through a
    /// nonlinear term it keeps: it would not be invariant to the fault.
    fn check_nonlinear_terms_blind(
        &self,
        decoupled_sensors: &[usize],
        c_star: &[f64],
        tolerance: f64,
    ) -> Result<(), DesignError> {
        for &s in decoupled_sensors {
            if let Some(ch) = self.nonlinear_term_seeing(s, c_star, tolerance) {
                return Err(DesignError::NonlinearTermSeesSensor {
                    sensor: self.sensor_faults[s].name,
                    channel: ch.name,
                });
            }
        }
        Ok(())
    }
}

/// An entry at or below `bound` counts as a structural zero of the synthesis.
fn structural_zero(v: f64, bound: f64) -> bool {
    v.abs() <= bound
}

impl ReducedModel {
    /// Sensitivity row of the syndrome matrix: actuator faults, then sensor faults.
    pub fn syndrome_row(&self) -> Vec<u8> {
        self.sensitive_actuator
            .iter()
            .chain(&self.sensitive_sensor)
            .map(|&s| u8::from(s))
            .collect()
    }
}

/// The matrix of syndromes S (Section 4): rows are residuals, columns are
/// faults (actuator faults first, then sensor faults).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyndromeMatrix {
    /// S as rows of 0/1.
    pub rows: Vec<Vec<u8>>,
}

impl SyndromeMatrix {
    /// Builds S from a bank of reduced models.
    pub fn from_models(models: &[ReducedModel]) -> Self {
        Self {
            rows: models.iter().map(ReducedModel::syndrome_row).collect(),
        }
    }

    /// Number of fault columns.
    pub fn faults(&self) -> usize {
        self.rows.first().map_or(0, Vec::len)
    }

    /// Column j as a bit pattern over the residuals.
    pub fn column(&self, j: usize) -> Vec<u8> {
        self.rows.iter().map(|r| r[j]).collect()
    }

    /// Pairs of faults whose columns coincide (or a fault with a zero column,
    /// paired with itself): these cannot be told apart by this bank.
    pub fn indistinguishable(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for a in 0..self.faults() {
            let ca = self.column(a);
            if ca.iter().all(|&b| b == 0) {
                out.push((a, a));
            }
            for b in a + 1..self.faults() {
                if ca == self.column(b) {
                    out.push((a, b));
                }
            }
        }
        out
    }

    /// The fault whose column equals the residual pattern, if exactly one
    /// does (the bank isolates in [`crate::isolation`]; this is the
    /// definition its tests check S against).
    #[cfg(test)]
    fn isolate(&self, pattern: &[u8]) -> Option<usize> {
        let mut found = None;
        for j in 0..self.faults() {
            if self.rows.iter().zip(pattern).all(|(r, &p)| r[j] == p) {
                if found.is_some() {
                    return None;
                }
                found = Some(j);
            }
        }
        found
    }
}

#[cfg(test)]
mod tests;
