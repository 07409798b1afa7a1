//! Keyframe files for `nsdp animate` (SPEC 5): handle motions at times, interpolated to frames.
//!
//! ```json
//! { "fps": 24, "space": "mesh",
//!   "keys": [ { "time": 0.0, "handles": [ { "region": "head" }, { "vertices": [12], "offset": [0, 0, 0] } ] },
//!             { "time": 0.5, "handles": [ { "region": "head" }, { "vertices": [12], "offset": [0, 0.1, 0] } ] } ] }
//! ```
//!
//! Every key selects the same vertices (checked on the mesh); only the motions change. Frame `i` is at time
//! `t₀ + i / fps`, up to the last key; its targets follow a Catmull–Rom spline through the keys' targets
//! (tangent at key k: (p_{k+1} − p_{k−1}) / (t_{k+1} − t_{k−1}); at the ends the end key stands in for the
//! missing neighbour, one interval away), evaluated in model space. A handle whose target does not change
//! between two keys stays exactly there in between. A handle that rotates in some key (SPEC 5 `rotate`)
//! follows its rotation instead: the quaternion by slerp between the two keys around the frame (the shorter
//! way), pivot and offset on the same spline, so its vertices move on arcs, not chords. A frame on a key is
//! that key exactly.

use std::path::{Path, PathBuf};

use nsdp_geom::{Point3, Similarity};
use serde_json::Value;

use crate::handles::{
    check_keys, kind, parse_handles, parse_space, read_json, slerp, HandleError, HandleFile, Rotation, VertexHandles,
    IDENTITY,
};

/// Most frames one animation may have.
pub const MAX_FRAMES: usize = 10_000;

/// Frames per second when the file does not say.
pub const DEFAULT_FPS: f64 = 24.0;

/// A parsed keyframe file.
#[derive(Clone, Debug)]
pub struct Keyframes {
    fps: f64,
    /// (time, handles), times strictly increasing, at least one key.
    keys: Vec<(f64, HandleFile)>,
    path: Option<PathBuf>,
}

impl Keyframes {
    /// Parses and checks keyframe JSON (no mesh needed for these checks).
    pub fn parse(json: &str) -> Result<Keyframes, HandleError> {
        parse(json).map_err(|message| HandleError::Invalid { path: None, message })
    }

    /// Reads and parses a keyframe file; errors name it.
    pub fn read(path: &Path) -> Result<Keyframes, HandleError> {
        let mut keys = read_json(path, parse)?;
        keys.path = Some(path.to_path_buf());
        Ok(keys)
    }

    /// Frames per second.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Number of frames: every `1 / fps` from the first key's time to the last's.
    pub fn frame_count(&self) -> usize {
        let span = self.keys.last().map_or(0.0, |k| k.0) - self.keys[0].0;
        (span * self.fps + 1e-6).floor() as usize + 1
    }

    /// The handles of every frame, resolved on `mesh` (its vertices in their own units; `to_model` its
    /// model-space transform). Errors: a key that selects other vertices than the first key.
    pub fn frames(&self, mesh: &nsdp_geom::Mesh, to_model: &Similarity) -> Result<Vec<VertexHandles>, HandleError> {
        let invalid = |message: String| HandleError::Invalid { path: self.path.clone(), message };
        let mut resolved = Vec::with_capacity(self.keys.len());
        for (k, (_, handles)) in self.keys.iter().enumerate() {
            let r = handles.resolve(mesh, to_model).map_err(|e| match e {
                HandleError::Invalid { message, .. } => invalid(format!("keys[{k}].{message}")),
                other => other,
            })?;
            if let Some(first) = resolved.first() {
                let same = |a: &VertexHandles, b: &VertexHandles| {
                    a.targets.iter().zip(&b.targets).all(|(x, y)| x.is_some() == y.is_some())
                };
                if !same(first, &r) {
                    return Err(invalid(format!(
                        "keys[{k}] selects other vertices than keys[0] (every key must select the same vertices; \
                         only the motions change)"
                    )));
                }
            }
            resolved.push(r);
        }
        let times: Vec<f64> = self.keys.iter().map(|k| k.0).collect();
        let turning: Vec<bool> =
            (0..mesh.vertices.len()).map(|v| resolved.iter().any(|r| r.rotation(v).is_some())).collect();
        let n = self.frame_count();
        let mut frames = Vec::with_capacity(n);
        for i in 0..n {
            let t = times[0] + i as f64 / self.fps;
            // On a key (and clamped beyond the ends) a frame is that key, exactly.
            let on_key = if t <= times[0] { Some(0) } else { times.iter().position(|&k| k == t) };
            if let Some(k) = on_key.or((t >= times[times.len() - 1]).then_some(times.len() - 1)) {
                frames.push(resolved[k].clone());
                continue;
            }
            let mut frame = VertexHandles::translations(vec![None; mesh.vertices.len()]);
            for (v, &turns) in turning.iter().enumerate() {
                if resolved[0].targets[v].is_none() {
                    continue;
                }
                let target = if turns {
                    let (target, rotation) = turned(&times, &resolved, v, to_model.apply(mesh.vertices[v]), t);
                    if let Some(r) = rotation {
                        frame.rotations.resize(mesh.vertices.len(), None);
                        frame.rotations[v] = Some(r);
                    }
                    target
                } else {
                    let points: Vec<Point3> = resolved.iter().map(|r| r.targets[v].unwrap_or_default()).collect();
                    catmull_rom(&times, &points, t)
                };
                if !target.iter().all(|c| c.is_finite()) {
                    return Err(invalid(format!("frame {i}: the target of vertex {v} is not finite in model space")));
                }
                frame.targets[v] = Some(target);
            }
            frames.push(frame);
        }
        Ok(frames)
    }
}

/// Vertex `v` (at `p` in model space) of a handle that rotates in some key, at time `t` strictly between two
/// keys: its rotation by slerp between the two keys, its pivot and offset (what the target adds to the turn)
/// on Catmull–Rom splines through the keys' (a key where the handle does not turn takes the pivot of the
/// nearest key where it does). Returns the target and the rotation (`None` where it is the identity).
fn turned(times: &[f64], keys: &[VertexHandles], v: usize, p: Point3, t: f64) -> (Point3, Option<Rotation>) {
    let turning: Vec<usize> = (0..keys.len()).filter(|&k| keys[k].rotation(v).is_some()).collect();
    let pivots: Vec<Point3> = (0..keys.len())
        .map(|k| {
            let nearest = *turning.iter().min_by_key(|&&j| j.abs_diff(k)).expect("a turning key");
            keys[nearest].rotation(v).expect("turns").pivot
        })
        .collect();
    let quaternions: Vec<[f64; 4]> = keys.iter().map(|r| r.rotation(v).map_or(IDENTITY, |r| r.quaternion)).collect();
    let offsets: Vec<Point3> = (0..keys.len())
        .map(|k| {
            let turned = Rotation { quaternion: quaternions[k], pivot: pivots[k] }.apply(p);
            let target = keys[k].targets[v].expect("every key selects the same vertices");
            [0, 1, 2].map(|c| target[c] - turned[c])
        })
        .collect();
    let k = times.partition_point(|&x| x <= t) - 1;
    let s = (t - times[k]) / (times[k + 1] - times[k]);
    let quaternion = slerp(quaternions[k], quaternions[k + 1], s);
    let rotation = Rotation { quaternion, pivot: catmull_rom(times, &pivots, t) };
    let (turned, offset) = (rotation.apply(p), catmull_rom(times, &offsets, t));
    ([0, 1, 2].map(|c| turned[c] + offset[c]), (quaternion != IDENTITY).then_some(rotation))
}

/// The Catmull–Rom spline through `points` at `times` (see the module documentation), at `t` (clamped to the
/// keys' span).
fn catmull_rom(times: &[f64], points: &[Point3], t: f64) -> Point3 {
    let last = times.len() - 1;
    if last == 0 || t <= times[0] {
        return points[0];
    }
    if t >= times[last] {
        return points[last];
    }
    let k = times.partition_point(|&x| x <= t) - 1;
    if t == times[k] {
        return points[k];
    }
    let p = |i: usize| points[i].map(f64::from);
    let h = times[k + 1] - times[k];
    // Tangent at key i; the end keys stand in for their missing neighbours one interval away.
    let tangent = |i: usize| {
        let (a, ta) = if i == 0 { (p(0), times[0] - (times[1] - times[0])) } else { (p(i - 1), times[i - 1]) };
        let (b, tb) =
            if i == last { (p(last), times[last] + (times[last] - times[last - 1])) } else { (p(i + 1), times[i + 1]) };
        [0, 1, 2].map(|c| (b[c] - a[c]) / (tb - ta))
    };
    let (m0, m1) = (tangent(k), tangent(k + 1));
    let s = (t - times[k]) / h;
    let (s2, s3) = (s * s, s * s * s);
    let h01 = -2.0 * s3 + 3.0 * s2;
    let h10 = s3 - 2.0 * s2 + s;
    let h11 = s3 - s2;
    let (a, b) = (p(k), p(k + 1));
    // p_k + h01 (p_{k+1} − p_k) + …: a handle that holds still between two keys stays exactly put.
    [0, 1, 2].map(|c| {
        if a[c] == b[c] && m0[c] == 0.0 && m1[c] == 0.0 {
            points[k][c]
        } else {
            (a[c] + h01 * (b[c] - a[c]) + h * (h10 * m0[c] + h11 * m1[c])) as f32
        }
    })
}

fn parse(json: &str) -> Result<Keyframes, String> {
    let root: Value = serde_json::from_str(json).map_err(|e| format!("invalid JSON: {e}"))?;
    let obj = root.as_object().ok_or("the top level must be a JSON object with a \"keys\" list")?;
    check_keys(obj, &["fps", "space", "keys"], "top level")?;
    let fps = match obj.get("fps") {
        None => DEFAULT_FPS,
        Some(v) => match v.as_f64() {
            Some(f) if f.is_finite() && f > 0.0 && f <= 1000.0 => f,
            _ => return Err(format!("\"fps\" must be a number in (0, 1000], found {v}")),
        },
    };
    let space = parse_space(obj.get("space"))?;
    let list = match obj.get("keys") {
        Some(Value::Array(list)) if !list.is_empty() => list,
        Some(Value::Array(_)) => return Err("\"keys\" is empty (at least one key is needed)".into()),
        Some(other) => return Err(format!("\"keys\" must be a list, found {}", kind(other))),
        None => return Err("missing key \"keys\"".into()),
    };
    let mut keys: Vec<(f64, HandleFile)> = Vec::with_capacity(list.len());
    for (k, key) in list.iter().enumerate() {
        let at = format!("keys[{k}]");
        let key = key.as_object().ok_or_else(|| format!("{at} must be an object with \"time\" and \"handles\""))?;
        check_keys(key, &["time", "handles"], &at)?;
        let time = match key.get("time") {
            Some(v) => v.as_f64().filter(|t| t.is_finite()).ok_or_else(|| format!("{at}.time must be a number"))?,
            None => return Err(format!("{at}: missing key \"time\"")),
        };
        if let Some((previous, _)) = keys.last() {
            if time <= *previous {
                return Err(format!("{at}.time {time} is not after keys[{}].time {previous}", k - 1));
            }
        }
        let handles = parse_handles(space, key.get("handles"), &format!("{at}."))?;
        if let Some((_, first)) = keys.first() {
            if handles.entry_count() != first.entry_count() {
                return Err(format!(
                    "{at} has {} handle entries, keys[0] {} (every key lists the same entries in the same order)",
                    handles.entry_count(),
                    first.entry_count()
                ));
            }
        }
        keys.push((time, handles));
    }
    let keyframes = Keyframes { fps, keys, path: None };
    let span = keyframes.keys.last().unwrap().0 - keyframes.keys[0].0;
    if span * fps + 1.0 > MAX_FRAMES as f64 {
        return Err(format!(
            "the keys span {span} s, {} frames at {fps} fps: at most {MAX_FRAMES} frames",
            (span * fps).floor() + 1.0
        ));
    }
    Ok(keyframes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spline_passes_through_its_keys_and_holds_still_where_they_do() {
        let times = [0.0, 1.0, 3.0];
        let points = [[0.0, 5.0, 0.0], [1.0, 5.0, 2.0], [3.0, 5.0, 0.0]];
        for (t, p) in times.iter().zip(&points) {
            assert_eq!(catmull_rom(&times, &points, *t), *p);
        }
        for t in [0.1, 0.5, 1.7, 2.9] {
            assert_eq!(catmull_rom(&times, &points, t)[1], 5.0, "y holds still exactly");
        }
        // Clamped: before the first and after the last key the end keys hold.
        assert_eq!(catmull_rom(&times, &points, -1.0), points[0]);
        assert_eq!(catmull_rom(&times, &points, 9.0), points[2]);
        // x = t on these keys is linear in time and the spline reproduces it on the inner segment's tangents.
        let mid = catmull_rom(&times, &points, 2.0)[0];
        assert!((mid - 2.0).abs() < 0.2, "{mid}");
        // Smooth through key 1: equal slopes on both sides.
        let e = 1e-4;
        let left = (catmull_rom(&times, &points, 1.0)[2] - catmull_rom(&times, &points, 1.0 - e)[2]) / e as f32;
        let right = (catmull_rom(&times, &points, 1.0 + e)[2] - catmull_rom(&times, &points, 1.0)[2]) / e as f32;
        assert!((left - right).abs() < 1e-2, "{left} vs {right}");
    }

    fn key(time: f64, offset: f64) -> Value {
        serde_json::json!({ "time": time, "handles": [ { "vertices": [0], "offset": [0.0, 0.0, offset] } ] })
    }

    #[test]
    fn frames_span_the_keys() {
        let doc = serde_json::json!({ "fps": 10, "keys": [key(0.0, 0.0), key(0.5, 1.0)] });
        let k = Keyframes::parse(&doc.to_string()).unwrap();
        assert_eq!(k.frame_count(), 6);
        let mesh = nsdp_geom::Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2]],
        };
        let frames = k.frames(&mesh, &Similarity::identity()).unwrap();
        assert_eq!(frames.len(), 6);
        assert_eq!(frames[0].targets[0], Some([0.0, 0.0, 0.0]));
        assert_eq!(frames[5].targets[0], Some([0.0, 0.0, 1.0]));
        assert!(frames.iter().all(|f| f.targets[1].is_none()));
        let z: Vec<f32> = frames.iter().map(|f| f.targets[0].unwrap()[2]).collect();
        assert!(z.windows(2).all(|w| w[1] > w[0]), "monotone between two keys: {z:?}");
    }

    #[test]
    fn rotations_are_slerped_and_offsets_splined() {
        // Vertex 1 = (1, 0, 0) turns about +z through the origin: 0° at t = 0, 90° at t = 1, with a rising offset.
        let turn = |time: f64, degrees: f64, z: f64| {
            serde_json::json!({ "time": time, "handles": [ { "vertices": [1], "offset": [0.0, 0.0, z],
                "rotate": { "axis": [0, 0, 1], "degrees": degrees, "pivot": [0, 0, 0] } }, { "vertices": [0] } ] })
        };
        let doc = serde_json::json!({ "fps": 4, "keys": [turn(0.0, 0.0, 0.0), turn(1.0, 90.0, 1.0)] });
        let mesh = nsdp_geom::Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2]],
        };
        let frames = Keyframes::parse(&doc.to_string()).unwrap().frames(&mesh, &Similarity::identity()).unwrap();
        assert_eq!(frames.len(), 5);
        assert_eq!((frames[0].targets[1], frames[0].rotation(1)), (Some([1.0, 0.0, 0.0]), None));
        for (i, frame) in frames.iter().enumerate().skip(1) {
            // On the arc (unit distance from the axis) at 22.5° a frame: slerp, not the chord.
            let t = frame.targets[1].unwrap();
            let angle = (t[1] as f64).atan2(t[0] as f64).to_degrees();
            assert!((t[0].hypot(t[1]) - 1.0).abs() < 1e-6 && (angle - 22.5 * i as f64).abs() < 1e-4, "{i}: {t:?}");
            let z = catmull_rom(&[0.0, 1.0], &[[0.0; 3], [0.0, 0.0, 1.0]], i as f64 / 4.0)[2];
            assert!((t[2] - z).abs() < 1e-6, "{i}: {t:?} vs z {z}");
            let q = frame.rotation(1).unwrap().quaternion;
            assert!((q[3] - (11.25 * i as f64).to_radians().sin()).abs() < 1e-9, "{i}: {q:?}");
            assert_eq!(frame.targets[0], Some([0.0, 0.0, 0.0]));
        }
    }

    fn error(doc: Value) -> String {
        Keyframes::parse(&doc.to_string()).unwrap_err().to_string()
    }

    #[test]
    fn bad_keyframes_are_errors_naming_the_key() {
        assert!(error(serde_json::json!({ "keys": [] })).contains("empty"));
        assert!(error(serde_json::json!({ "keys": [key(1.0, 0.0), key(1.0, 1.0)] })).contains("keys[1].time"));
        assert!(error(serde_json::json!({ "fps": 0, "keys": [key(0.0, 0.0)] })).contains("fps"));
        assert!(error(serde_json::json!({ "keys": [key(0.0, 0.0), key(1e6, 1.0)] })).contains("at most"));
        assert!(error(serde_json::json!({ "keys": [{ "time": 0.0 }] })).contains("keys[0].missing key"));
        assert!(error(serde_json::json!({ "keys": [key(0.0, 0.0)], "loop": true })).contains("unknown key"));
        let extra = serde_json::json!({ "time": 1.0, "handles": [ { "vertices": [0] }, { "vertices": [1] } ] });
        assert!(error(serde_json::json!({ "keys": [key(0.0, 0.0), extra] })).contains("keys[1] has 2 handle entries"));
        let mesh = nsdp_geom::Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2]],
        };
        let other = serde_json::json!({ "time": 1.0, "handles": [ { "vertices": [1] } ] });
        let k = Keyframes::parse(&serde_json::json!({ "keys": [key(0.0, 0.0), other] }).to_string()).unwrap();
        let e = k.frames(&mesh, &Similarity::identity()).unwrap_err().to_string();
        assert!(e.contains("keys[1] selects other vertices"), "{e}");
        let out = serde_json::json!({ "time": 1.0, "handles": [ { "vertices": [7] } ] });
        let k = Keyframes::parse(&serde_json::json!({ "keys": [key(0.0, 0.0), out] }).to_string()).unwrap();
        let e = k.frames(&mesh, &Similarity::identity()).unwrap_err().to_string();
        assert!(e.contains("keys[1].handles[0].vertices[0]"), "{e}");
    }
}
