//! Points in 3-D and the squared distance every kernel of the crate compares.

/// A point (or vector) in 3-D, `[x, y, z]`.
pub type Point3 = [f32; 3];

/// Squared Euclidean distance, evaluated EXACTLY as `(dx*dx + dy*dy) + dz*dz` with `d = a - b` in f32,
/// the order the reference kernels use, so FPS and kNN tie-breaks match bit for bit.
#[inline(always)]
pub fn squared_distance(a: Point3, b: Point3) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    (dx * dx + dy * dy) + dz * dz
}
