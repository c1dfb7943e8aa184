//! The model parameters a user could get wrong: their configuration keys, how to read and set
//! each in the file's values, and a step of the order of a realistic uncertainty. One table for
//! the tolerance study (`study::systematics`) and the nuisance parameters the estimator
//! marginalises (`[estimator] nuisance`, [`crate::nuisance`]).

use super::RawConfig;

/// A parameter a user could get wrong: its configuration key, how to read and set it, and the
/// step δθ of the paired runs (in the key's unit).
#[derive(Debug, Clone, Copy)]
pub struct Parameter {
    pub key: &'static str,
    pub unit: &'static str,
    pub step: f64,
    /// The likelihood does not model it (the analyses refuse a configuration that moves it):
    /// it is varied in the simulation only, never a nuisance parameter.
    pub simulated_only: bool,
    /// The configured value is a symmetry point of the experiment (a source offset across the
    /// axis, a tilt of the polarisation: mirrored, they give the same experiment), so the bias is
    /// even in δθ: [`crate::study::systematics`] measures it on one side, as b(δθ)/δθ².
    pub symmetric: bool,
    get: fn(&RawConfig) -> Option<f64>,
    set: fn(&mut RawConfig, f64),
}

impl Parameter {
    /// The parameter's value in `raw` (`None` when the configuration does not have it: a floor
    /// in the open cylinder, an isotropic trap frequency in a per-axis trap).
    pub fn value(&self, raw: &RawConfig) -> Option<f64> {
        (self.get)(raw)
    }

    /// Set the parameter's value in `raw` (validate the result: [`super::Config::from_raw`]).
    pub fn set_value(&self, raw: &mut RawConfig, x: f64) {
        (self.set)(raw, x)
    }

    /// The same parameter varied by another step.
    pub fn with_step(self, step: f64) -> Parameter {
        Parameter { step, ..self }
    }
}

/// The parameters of the study, with steps of the order of a realistic uncertainty (small
/// enough for the bias to be linear, large enough for it to be resolved).
pub const PARAMETERS: [Parameter; 17] = [
    Parameter {
        key: "disks.height_m",
        unit: "m",
        step: 1e-3,
        get: |r| (r.disks.radius_m > 0.0).then_some(r.disks.height_m),
        set: |r, x| r.disks.height_m = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "disks.radius_m",
        unit: "m",
        step: 2e-3,
        get: |r| (r.disks.radius_m > 0.0).then_some(r.disks.radius_m),
        set: |r, x| r.disks.radius_m = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "chamber.radius_m",
        unit: "m",
        // Within the 1 mm a reported point may lie off its surface (beyond it, the wall's
        // events are refused as off the analysed wall).
        step: 5e-4,
        get: |r| Some(r.chamber.radius_m),
        set: |r, x| r.chamber.radius_m = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "chamber.floor_z_m",
        unit: "m",
        step: 1e-2,
        get: |r| r.chamber.floor_z_m,
        set: |r, x| r.chamber.floor_z_m = Some(x),
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "chamber.ceiling_z_m",
        unit: "m",
        step: 1e-2,
        get: |r| r.chamber.ceiling_z_m,
        set: |r, x| r.chamber.ceiling_z_m = Some(x),
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "source.excess_energy_ueV",
        unit: "µeV",
        step: 5.0,
        get: |r| Some(r.source.excess_energy_uev),
        set: |r, x| r.source.excess_energy_uev = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "source.trap_frequency_hz",
        unit: "Hz",
        step: 1e5,
        get: |r| r.source.trap_frequency_hz,
        set: |r, x| r.source.trap_frequency_hz = Some(x),
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "source.tau_s",
        unit: "s",
        step: 5e-5,
        get: |r| Some(r.source.tau_s),
        set: |r, x| r.source.tau_s = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "detector.time_resolution_s",
        unit: "s",
        step: 5e-5,
        get: |r| (r.detector.time_resolution_s > 0.0).then_some(r.detector.time_resolution_s),
        set: |r, x| r.detector.time_resolution_s = x,
        simulated_only: false,
        symmetric: false,
    },
    // An efficiency is varied where it is below 1 (1 cannot be exceeded): the events' share
    // between the surfaces, which ε̄(g) corrects for, is then misjudged.
    Parameter {
        key: "detector.efficiency_wall",
        unit: "",
        step: 0.02,
        get: |r| (r.detector.efficiency_wall < 1.0).then_some(r.detector.efficiency_wall),
        set: |r, x| r.detector.efficiency_wall = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "detector.efficiency_floor",
        unit: "",
        step: 0.02,
        get: |r| {
            (r.chamber.floor_z_m.is_some() && r.detector.efficiency_floor < 1.0).then_some(r.detector.efficiency_floor)
        },
        set: |r, x| r.detector.efficiency_floor = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "detector.efficiency_ceiling",
        unit: "",
        step: 0.02,
        get: |r| {
            (r.chamber.ceiling_z_m.is_some() && r.detector.efficiency_ceiling < 1.0)
                .then_some(r.detector.efficiency_ceiling)
        },
        set: |r, x| r.detector.efficiency_ceiling = x,
        simulated_only: false,
        symmetric: false,
    },
    Parameter {
        key: "detector.position_resolution_m",
        unit: "m",
        step: 5e-4,
        get: |r| (r.detector.position_resolution_m > 0.0).then_some(r.detector.position_resolution_m),
        set: |r, x| r.detector.position_resolution_m = x,
        simulated_only: false,
        symmetric: false,
    },
    // The source's position and the polarisation's tilt: the analyses take the source at the
    // origin and ε along its nominal axis, and the simulation moves them.
    Parameter {
        key: "source.offset_x_m",
        unit: "m",
        step: 1e-3,
        get: |r| Some(r.source.offset_m.unwrap_or_default()[0]),
        set: |r, x| r.source.offset_m.get_or_insert_default()[0] = x,
        simulated_only: true,
        symmetric: true,
    },
    Parameter {
        key: "source.offset_y_m",
        unit: "m",
        step: 1e-3,
        get: |r| Some(r.source.offset_m.unwrap_or_default()[1]),
        set: |r, x| r.source.offset_m.get_or_insert_default()[1] = x,
        simulated_only: true,
        symmetric: true,
    },
    Parameter {
        key: "source.offset_z_m",
        unit: "m",
        step: 5e-4,
        get: |r| Some(r.source.offset_m.unwrap_or_default()[2]),
        set: |r, x| r.source.offset_m.get_or_insert_default()[2] = x,
        simulated_only: true,
        symmetric: false,
    },
    Parameter {
        key: "source.polarisation_tilt_deg",
        unit: "°",
        step: 5.0,
        get: |r| Some(r.source.polarisation_tilt_deg.unwrap_or_default()),
        set: |r, x| r.source.polarisation_tilt_deg = Some(x),
        simulated_only: true,
        symmetric: true,
    },
];

/// The parameter named `key`.
pub fn parameter(key: &str) -> Option<Parameter> {
    PARAMETERS.iter().copied().find(|p| p.key == key)
}
