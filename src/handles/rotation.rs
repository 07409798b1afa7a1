//! Handle rotations (SPEC 5 `rotate`): unit quaternions about a pivot, in model space, f64 arithmetic.

use nsdp_geom::{cross, Point3};

/// A rotation of a handle's vertices about a pivot, in model space: p ↦ R (p − pivot) + pivot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rotation {
    /// Unit quaternion (w, x, y, z) of R, w ≥ 0.
    pub quaternion: [f64; 4],
    /// The point R turns about.
    pub pivot: Point3,
}

impl Rotation {
    /// `degrees` about the unit `axis` (model space) through `pivot`; `None` for a whole number of turns
    /// (0°, 360°, …: no rotation, exactly as if `rotate` were absent).
    pub fn new(axis: [f64; 3], degrees: f64, pivot: Point3) -> Option<Rotation> {
        let turned = degrees.rem_euclid(360.0);
        if turned == 0.0 {
            return None;
        }
        let (sin, cos) = (0.5 * turned.to_radians()).sin_cos();
        let q = [cos, axis[0] * sin, axis[1] * sin, axis[2] * sin];
        Some(Rotation { quaternion: positive(q), pivot })
    }

    /// R (p − pivot) + pivot.
    pub fn apply(&self, p: Point3) -> Point3 {
        let c = self.pivot.map(f64::from);
        let r = rotate(self.quaternion, [0, 1, 2].map(|k| p[k] as f64 - c[k]));
        [0, 1, 2].map(|k| (r[k] + c[k]) as f32)
    }
}

/// `v` rotated by the unit quaternion `q`: v + 2w (u × v) + 2 u × (u × v), u = (x, y, z).
pub(crate) fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let u = [q[1], q[2], q[3]];
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [0, 1, 2].map(|k| v[k] + q[0] * t[k] + ut[k])
}

/// The shorter-arc spherical interpolation from `a` (s = 0) to `b` (s = 1), a unit quaternion with w ≥ 0.
pub(crate) fn slerp(a: [f64; 4], b: [f64; 4], s: f64) -> [f64; 4] {
    let mut dot: f64 = (0..4).map(|k| a[k] * b[k]).sum();
    let b = if dot < 0.0 {
        dot = -dot;
        b.map(|c| -c)
    } else {
        b
    };
    let (wa, wb) = if dot > 1.0 - 1e-12 {
        (1.0 - s, s) // (nearly) the same rotation: the chord is the arc
    } else {
        let angle = dot.min(1.0).acos();
        let sin = angle.sin();
        (((1.0 - s) * angle).sin() / sin, (s * angle).sin() / sin)
    };
    let q: [f64; 4] = [0, 1, 2, 3].map(|k| wa * a[k] + wb * b[k]);
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    positive(q.map(|c| c / n))
}

/// The identity quaternion.
pub(crate) const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

/// `q` or `−q` (the same rotation), whichever has w ≥ 0.
fn positive(q: [f64; 4]) -> [f64; 4] {
    if q[0] < 0.0 {
        q.map(|c| -c)
    } else {
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() < 1e-12)
    }

    #[test]
    fn quarter_turn_about_z_takes_x_to_y() {
        let r = Rotation::new([0.0, 0.0, 1.0], 90.0, [0.0; 3]).unwrap();
        assert!(close(rotate(r.quaternion, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        // About a pivot: (2, 1, 0) about (1, 1, 0) → (1, 2, 0).
        let r = Rotation::new([0.0, 0.0, 1.0], 90.0, [1.0, 1.0, 0.0]).unwrap();
        let p = r.apply([2.0, 1.0, 0.0]);
        assert!(close(p.map(f64::from), [1.0, 2.0, 0.0]), "{p:?}");
    }

    #[test]
    fn whole_turns_are_no_rotation_and_negative_angles_turn_back() {
        for d in [0.0, 360.0, -720.0, 1080.0] {
            assert_eq!(Rotation::new([1.0, 0.0, 0.0], d, [0.0; 3]), None, "{d}");
        }
        let a = Rotation::new([0.0, 1.0, 0.0], -30.0, [0.0; 3]).unwrap();
        let b = Rotation::new([0.0, 1.0, 0.0], 330.0, [0.0; 3]).unwrap();
        assert!((0..4).all(|k| (a.quaternion[k] - b.quaternion[k]).abs() < 1e-12), "{a:?} {b:?}");
    }

    #[test]
    fn slerp_halves_the_angle_and_takes_the_shorter_arc() {
        let q = |d: f64| Rotation::new([0.0, 0.0, 1.0], d, [0.0; 3]).map_or(IDENTITY, |r| r.quaternion);
        let half = slerp(IDENTITY, q(90.0), 0.5);
        assert!((0..4).all(|k| (half[k] - q(45.0)[k]).abs() < 1e-12), "{half:?}");
        // 0° → 270° is 90° the other way: the middle is −45°.
        let mid = slerp(IDENTITY, q(270.0), 0.5);
        assert!((0..4).all(|k| (mid[k] - q(-45.0)[k]).abs() < 1e-12), "{mid:?}");
        let same = slerp(q(30.0), q(30.0), 0.3);
        assert!((0..4).all(|k| (same[k] - q(30.0)[k]).abs() < 1e-12), "{same:?}");
    }
}
