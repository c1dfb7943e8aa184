//! Physical constants (CODATA 2018, SI units), the single source of truth for the crate.
//!
//! Values as listed in `shared/docs/physics.md`; the quantum-reflection fit constants are those
//! of the seed paper's interpolation formula (Rousselle et al., arXiv:2111.06722, eq. interpolation).

/// Mass of the antihydrogen atom M, in kg.
pub const ANTIHYDROGEN_MASS_KG: f64 = 1.673_557_5e-27;
/// Electron (positron) mass m_e, in kg.
pub const ELECTRON_MASS_KG: f64 = 9.109_383_701_5e-31;
/// Reduced Planck constant ħ, in J s.
pub const HBAR_J_S: f64 = 1.054_571_817e-34;
/// Elementary charge e, in C (1 eV = e J).
pub const ELEMENTARY_CHARGE_C: f64 = 1.602_176_634e-19;

/// Imaginary part |b| of the scattering length for a perfectly reflecting mirror, in m
/// (Dufour et al. 2014, as used by the seed paper).
pub const QR_SCATTERING_LENGTH_PERFECT_MIRROR_M: f64 = 28.75e-9;
/// Fit constant α of the quantum-reflection interpolation formula.
pub const QR_ALPHA: f64 = 0.7088;
/// Fit constant β of the quantum-reflection interpolation formula.
pub const QR_BETA: f64 = 0.5163;

/// Reference value g0 of the seed paper, in m/s².
pub const G0_M_S2: f64 = 9.81;
