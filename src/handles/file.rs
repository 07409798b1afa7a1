//! A handle file as parsed (SPEC 5): its space and entries, each a selection, a motion and an optional
//! rotation, before any mesh is known.

use std::path::PathBuf;

use nsdp_geom::Point3;

/// Partial range of the release's region definitions, in model units (SPEC 5).
pub const REGION_RANGE: f32 = 0.1;

/// The space the file's `sphere`, `offset` and `target` numbers are given in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Space {
    /// Input units of the mesh (the default); mapped with the mesh's model-space transform.
    Mesh,
    /// Model space (SPEC 4); used as they are.
    Model,
}

/// A named region of the release, evaluated on the normalised source's bounding box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    /// y < y_min + r (the animal faces −y).
    Head,
    /// y > y_max − r.
    Tail,
    /// z < z_min + r.
    Feet,
    /// Feet with x > 0 (left) or x < 0 (right), and y < 0 (front) or y > 0 (back).
    Foot { left: bool, front: bool },
}

pub(super) const REGION_NAMES: [(&str, Region); 7] = [
    ("head", Region::Head),
    ("tail", Region::Tail),
    ("feet", Region::Feet),
    ("front-left-foot", Region::Foot { left: true, front: true }),
    ("front-right-foot", Region::Foot { left: false, front: true }),
    ("back-left-foot", Region::Foot { left: true, front: false }),
    ("back-right-foot", Region::Foot { left: false, front: false }),
];

/// The names of the region presets, in SPEC 5 order.
pub fn region_names() -> impl Iterator<Item = &'static str> {
    REGION_NAMES.iter().map(|(name, _)| *name)
}

impl Region {
    pub(super) fn contains(self, p: Point3, min: Point3, max: Point3) -> bool {
        let r = REGION_RANGE;
        match self {
            Region::Head => p[1] < min[1] + r,
            Region::Tail => p[1] > max[1] - r,
            Region::Feet => p[2] < min[2] + r,
            Region::Foot { left, front } => {
                let side = if left { p[0] > 0.0 } else { p[0] < 0.0 };
                let end = if front { p[1] < 0.0 } else { p[1] > 0.0 };
                Region::Feet.contains(p, min, max) && side && end
            }
        }
    }

    pub(super) fn name(self) -> &'static str {
        REGION_NAMES.iter().find(|(_, r)| *r == self).map(|(n, _)| *n).unwrap_or("?")
    }
}

/// How an entry chooses its vertices.
#[derive(Clone, Debug, PartialEq)]
pub(super) enum Selection {
    /// Indices as given (u64 so that huge values are reported as out of range, not wrapped).
    Vertices(Vec<u64>),
    Region(Region),
    Sphere {
        center: Point3,
        radius: f32,
    },
}

/// What happens to the selected vertices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Motion {
    /// Held where they are.
    Pinned,
    Offset(Point3),
    /// Single vertex only.
    Target(Point3),
}

/// An entry's `rotate`, as the file gives it (in the file's `space`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Rotate {
    /// Not zero (checked when parsed); its length does not matter.
    pub(super) axis: Point3,
    pub(super) degrees: f64,
    /// `None`: the centroid of the entry's selection.
    pub(super) pivot: Option<Point3>,
}

#[derive(Clone, Debug, PartialEq)]
pub(super) struct Entry {
    pub(super) selection: Selection,
    pub(super) motion: Motion,
    /// Turns the selection about a pivot before `motion`'s offset (SPEC 5); never with a target.
    pub(super) rotate: Option<Rotate>,
}

/// A parsed, validated handle file (SPEC 5).
#[derive(Clone, Debug, PartialEq)]
pub struct HandleFile {
    pub(super) space: Space,
    pub(super) entries: Vec<Entry>,
    /// Where it was read from, so that `resolve` errors name the file too.
    pub(super) path: Option<PathBuf>,
}

impl HandleFile {
    /// Number of entries in the `handles` list.
    pub fn entry_count(&self) -> usize {
        self.entries.len()
    }

    /// The file's `space`.
    pub fn space(&self) -> Space {
        self.space
    }
}
