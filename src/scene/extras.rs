//! `extras.lumel` parameters (DESIGN.md, "Scene contract"), read from the raw JSON so that every
//! object kind (scene, node, material, light) is handled the same way. A value of the wrong type
//! is an error naming the object and the key; unknown keys are warnings (typos stay visible).

use anyhow::{Result, bail};
use glam::Vec3;
use serde_json::Value;

/// The `extras.lumel` object of a JSON object, if any.
pub fn lumel(obj: Option<&Value>) -> Option<&serde_json::Map<String, Value>> {
    obj?.get("extras")?.get("lumel")?.as_object()
}

pub fn check_keys(
    map: &serde_json::Map<String, Value>,
    allowed: &[&str],
    what: &str,
    warnings: &mut Vec<String>,
) {
    for k in map.keys() {
        if !allowed.contains(&k.as_str()) {
            warnings.push(format!(
                "{what}: unknown extras.lumel key '{k}' ignored (known: {})",
                allowed.join(", ")
            ));
        }
    }
}

pub fn f32_of(v: &Value, what: &str, key: &str) -> Result<f32> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x as f32),
        _ => bail!("{what}: extras.lumel.{key} must be a finite number, got {v}"),
    }
}

pub fn bool_of(v: &Value, what: &str, key: &str) -> Result<bool> {
    v.as_bool()
        .ok_or_else(|| anyhow::anyhow!("{what}: extras.lumel.{key} must be true or false, got {v}"))
}

/// A number (grey) or an `[r, g, b]` array.
pub fn rgb_of(v: &Value, what: &str, key: &str) -> Result<Vec3> {
    if let Some(x) = v.as_f64()
        && x.is_finite()
    {
        return Ok(Vec3::splat(x as f32));
    }
    if let Some(a) = v.as_array()
        && a.len() == 3
    {
        let c: Vec<f32> = a
            .iter()
            .filter_map(|x| x.as_f64())
            .filter(|x| x.is_finite())
            .map(|x| x as f32)
            .collect();
        if c.len() == 3 {
            return Ok(Vec3::new(c[0], c[1], c[2]));
        }
    }
    bail!("{what}: extras.lumel.{key} must be a number or [r, g, b] of finite numbers, got {v}")
}

pub fn vec3_of(v: &Value, what: &str, key: &str) -> Result<[f32; 3]> {
    match v.as_array() {
        Some(a) if a.len() == 3 => {
            let mut out = [0.0; 3];
            for (o, x) in out.iter_mut().zip(a) {
                *o = f32_of(x, what, key)?;
            }
            Ok(out)
        }
        _ => bail!("{what}: {key} must be an array of 3 numbers, got {v}"),
    }
}
