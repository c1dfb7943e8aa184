//! Annihilation events: what the detector records, and what the simulator knows besides.

use std::fmt;
use std::str::FromStr;

use crate::physics::geometry::Vec3;

/// A surface where an atom can annihilate. The discriminants are the `SURFACE_*` constants of
/// `msg/AnnihilationEvent.msg` and the `surface` byte of the shared-memory layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Surface {
    Wall = 0,
    Floor = 1,
    Ceiling = 2,
    DiskUpper = 3,
    DiskLower = 4,
}

impl Surface {
    pub const ALL: [Surface; 5] = [
        Surface::Wall,
        Surface::Floor,
        Surface::Ceiling,
        Surface::DiskUpper,
        Surface::DiskLower,
    ];

    /// The name used in CSV files.
    pub fn as_str(self) -> &'static str {
        match self {
            Surface::Wall => "wall",
            Surface::Floor => "floor",
            Surface::Ceiling => "ceiling",
            Surface::DiskUpper => "disk_upper",
            Surface::DiskLower => "disk_lower",
        }
    }

    /// The wire code (`SURFACE_*`).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// Decode a wire code; `None` for an unknown code.
    pub fn from_code(code: u8) -> Option<Surface> {
        Surface::ALL.get(code as usize).copied()
    }

    /// Wall, floor and ceiling carry the information on g; the disks are counted, not used.
    pub fn is_chamber(self) -> bool {
        matches!(self, Surface::Wall | Surface::Floor | Surface::Ceiling)
    }
}

impl fmt::Display for Surface {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An unknown surface name (quoted cut to [`crate::text::EXCERPT_CHARS`] characters).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown surface `{}`, expected one of wall, floor, ceiling, disk_upper, disk_lower",
    crate::text::excerpt(.0)
)]
pub struct UnknownSurface(pub String);

impl FromStr for Surface {
    type Err = UnknownSurface;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Surface::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| UnknownSurface(s.to_string()))
    }
}

/// One annihilation as the detector records it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Index of the atom in its run (0-based).
    pub event_id: u64,
    /// Point of annihilation, m.
    pub position_m: Vec3,
    /// Detected time since the photodetachment trigger (time of flight + t0), s.
    pub t_s: f64,
    pub surface: Surface,
}

/// A simulated annihilation: the detector's event plus the truth a detector does not know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimEvent {
    pub event: Event,
    /// Time of flight from the photodetachment to the annihilation, s.
    pub tof_s: f64,
    /// Number of quantum reflections before the annihilation.
    pub reflections: u32,
    /// How many of them were on the chamber wall.
    pub wall_reflections: u32,
}
