//! The physical model of the experiment: chamber geometry, initial velocity, photodetachment
//! time, quantum reflection and the detector's response. Pure functions of the configuration,
//! no I/O.

pub mod detector;
pub mod geometry;
pub mod photodetachment;
pub mod reflection;
pub mod velocity;
