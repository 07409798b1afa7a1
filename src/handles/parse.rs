//! Parsing handle files: serde_json values checked by hand so every message can name the entry and key.

use std::path::Path;

use nsdp_geom::Point3;
use serde_json::{Map, Value};

use super::error::HandleError;
use super::file::{Entry, HandleFile, Motion, Rotate, Selection, Space, REGION_NAMES};

impl HandleFile {
    /// Parse and validate handle-file JSON (no mesh needed for these checks).
    pub fn parse(json: &str) -> Result<Self, HandleError> {
        parse_file(json).map_err(|message| HandleError::Invalid { path: None, message })
    }

    /// Read and parse a handle file; errors name the file.
    pub fn read(path: &Path) -> Result<Self, HandleError> {
        let mut file = read_json(path, parse_file)?;
        file.path = Some(path.to_path_buf());
        Ok(file)
    }
}

/// Reads the JSON file at `path` and parses it with `parse`; errors (reading or parsing) name the file.
pub(crate) fn read_json<T>(path: &Path, parse: impl FnOnce(&str) -> Result<T, String>) -> Result<T, HandleError> {
    let text = std::fs::read_to_string(path).map_err(|source| HandleError::Io { path: path.to_path_buf(), source })?;
    parse(&text).map_err(|message| HandleError::Invalid { path: Some(path.to_path_buf()), message })
}

fn parse_file(json: &str) -> Result<HandleFile, String> {
    let root: Value = serde_json::from_str(json).map_err(|e| format!("invalid JSON: {e}"))?;
    let obj = root.as_object().ok_or("the top level must be a JSON object with a \"handles\" list")?;
    check_keys(obj, &["space", "handles"], "top level")?;
    parse_handles(parse_space(obj.get("space"))?, obj.get("handles"), "")
}

/// A file's `"space"` (absent: `"mesh"`).
pub(crate) fn parse_space(value: Option<&Value>) -> Result<Space, String> {
    match value {
        None => Ok(Space::Mesh),
        Some(Value::String(s)) if s == "mesh" => Ok(Space::Mesh),
        Some(Value::String(s)) if s == "model" => Ok(Space::Model),
        Some(other) => Err(format!("\"space\" must be \"mesh\" or \"model\", found {other}")),
    }
}

/// A `"handles"` list (`at`: where it sits, for messages, e.g. `keys[2].`) in `space`.
pub(crate) fn parse_handles(space: Space, list: Option<&Value>, at: &str) -> Result<HandleFile, String> {
    let list = match list {
        Some(Value::Array(list)) => list,
        Some(other) => return Err(format!("{at}\"handles\" must be a list, found {}", kind(other))),
        None => return Err(format!("{at}missing key \"handles\"")),
    };
    let entries = list
        .iter()
        .enumerate()
        .map(|(e, v)| parse_entry(e, v).map_err(|m| format!("{at}{m}")))
        .collect::<Result<_, _>>()?;
    Ok(HandleFile { space, entries, path: None })
}

fn parse_entry(e: usize, value: &Value) -> Result<Entry, String> {
    let at = format!("handles[{e}]");
    let obj = value.as_object().ok_or_else(|| format!("{at}: must be an object, found {}", kind(value)))?;
    check_keys(obj, &["vertices", "region", "sphere", "offset", "target", "rotate"], &at)?;
    let selectors: Vec<&str> = ["vertices", "region", "sphere"].into_iter().filter(|k| obj.contains_key(*k)).collect();
    let selection = match selectors.as_slice() {
        ["vertices"] => Selection::Vertices(parse_indices(&at, &obj["vertices"])?),
        ["region"] => {
            let name = obj["region"].as_str().ok_or_else(|| format!("{at}.region: must be a string"))?;
            let region = REGION_NAMES.iter().find(|(n, _)| *n == name).map(|(_, r)| *r).ok_or_else(|| {
                let names: Vec<&str> = REGION_NAMES.iter().map(|(n, _)| *n).collect();
                format!("{at}.region: unknown region \"{name}\" (one of {})", names.join(", "))
            })?;
            Selection::Region(region)
        }
        ["sphere"] => parse_sphere(&at, &obj["sphere"])?,
        [] => return Err(format!("{at}: selects nothing: give one of \"vertices\", \"region\", \"sphere\"")),
        several => {
            return Err(format!(
                "{at}: give only one of \"vertices\", \"region\", \"sphere\" (found {})",
                several.join(", ")
            ))
        }
    };
    let motion = match (obj.get("offset"), obj.get("target")) {
        (None, None) => Motion::Pinned,
        (Some(o), None) => Motion::Offset(parse_vec3(&format!("{at}.offset"), o)?),
        (None, Some(t)) => Motion::Target(parse_vec3(&format!("{at}.target"), t)?),
        (Some(_), Some(_)) => return Err(format!("{at}: give \"offset\" or \"target\", not both")),
    };
    if let (Selection::Vertices(list), Motion::Target(_)) = (&selection, motion) {
        if list.len() > 1 {
            return Err(format!(
                "{at}.target: a target moves a single vertex, but \"vertices\" lists {} (use \"offset\")",
                list.len()
            ));
        }
    }
    let rotate = obj.get("rotate").map(|r| parse_rotate(&at, r)).transpose()?;
    if rotate.is_some() && matches!(motion, Motion::Target(_)) {
        return Err(format!(
            "{at}: \"rotate\" turns a selection about a pivot, not with a \"target\" (use \"offset\")"
        ));
    }
    Ok(Entry { selection, motion, rotate })
}

/// `{"axis": [x, y, z], "degrees": d, "pivot": [x, y, z]}`, pivot optional, axis not zero.
fn parse_rotate(at: &str, value: &Value) -> Result<Rotate, String> {
    let at = format!("{at}.rotate");
    let obj = value.as_object().ok_or_else(|| {
        format!("{at}: must be an object {{\"axis\": [x, y, z], \"degrees\": d, \"pivot\": [x, y, z]}}")
    })?;
    check_keys(obj, &["axis", "degrees", "pivot"], &at)?;
    let axis =
        parse_vec3(&format!("{at}.axis"), obj.get("axis").ok_or_else(|| format!("{at}: missing key \"axis\""))?)?;
    if axis.iter().all(|&c| c == 0.0) || !axis.iter().map(|&c| c as f64 * c as f64).sum::<f64>().is_normal() {
        return Err(format!("{at}.axis: must not be zero, found {}", obj["axis"]));
    }
    let degrees_value = obj.get("degrees").ok_or_else(|| format!("{at}: missing key \"degrees\""))?;
    let degrees = degrees_value
        .as_f64()
        .filter(|d| d.is_finite())
        .ok_or_else(|| format!("{at}.degrees: must be a finite number, found {degrees_value}"))?;
    let pivot = obj.get("pivot").map(|p| parse_vec3(&format!("{at}.pivot"), p)).transpose()?;
    Ok(Rotate { axis, degrees, pivot })
}

fn parse_indices(at: &str, value: &Value) -> Result<Vec<u64>, String> {
    let list = value
        .as_array()
        .ok_or_else(|| format!("{at}.vertices: must be a list of vertex indices, found {}", kind(value)))?;
    if list.is_empty() {
        return Err(format!("{at}.vertices: empty selection"));
    }
    list.iter()
        .enumerate()
        .map(|(j, v)| {
            v.as_u64()
                .ok_or_else(|| format!("{at}.vertices[{j}]: must be a non-negative integer vertex index, found {v}"))
        })
        .collect()
}

fn parse_sphere(at: &str, value: &Value) -> Result<Selection, String> {
    let at = format!("{at}.sphere");
    let obj =
        value.as_object().ok_or_else(|| format!("{at}: must be an object {{\"center\": [x, y, z], \"radius\": r}}"))?;
    check_keys(obj, &["center", "radius"], &at)?;
    let center =
        parse_vec3(&format!("{at}.center"), obj.get("center").ok_or_else(|| format!("{at}: missing key \"center\""))?)?;
    let radius_value = obj.get("radius").ok_or_else(|| format!("{at}: missing key \"radius\""))?;
    let radius = finite_f32(radius_value)
        .filter(|r| *r > 0.0)
        .ok_or_else(|| format!("{at}.radius: must be a finite number > 0, found {radius_value}"))?;
    Ok(Selection::Sphere { center, radius })
}

fn parse_vec3(at: &str, value: &Value) -> Result<Point3, String> {
    let bad = || format!("{at}: must be a list of 3 finite numbers, found {value}");
    let list = value.as_array().filter(|l| l.len() == 3).ok_or_else(bad)?;
    let mut p = [0.0f32; 3];
    for (k, v) in list.iter().enumerate() {
        p[k] = finite_f32(v).ok_or_else(bad)?;
    }
    Ok(p)
}

/// A JSON number that is finite as f32 (a value beyond f32's range counts as non-finite).
fn finite_f32(value: &Value) -> Option<f32> {
    value.as_f64().map(|x| x as f32).filter(|x| x.is_finite())
}

pub(crate) fn check_keys(obj: &Map<String, Value>, allowed: &[&str], at: &str) -> Result<(), String> {
    match obj.keys().find(|k| !allowed.contains(&k.as_str())) {
        Some(k) => Err(format!("{at}: unknown key \"{k}\" (allowed: {})", allowed.join(", "))),
        None => Ok(()),
    }
}

pub(crate) fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}
