//! `--lights FILE`: lights and scene settings for a level that ships without them (DESIGN.md).
//! Each light is a KHR_lights_punctual light object plus a world-space `position` (point, spot)
//! or `direction` (spot, directional: the way the light shines).

use super::Scene;
use super::extras::{rgb_of, vec3_of};
use super::load::parse_light;
use anyhow::{Context, Result, anyhow, bail};
use glam::Vec3;
use serde_json::Value;
use std::path::Path;

pub fn apply(scene: &mut Scene, path: &Path) -> Result<()> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{name}: cannot read lights file"))?;
    let v: Value =
        serde_json::from_str(&text).map_err(|e| anyhow!("{name}: not valid JSON: {e}"))?;
    apply_value(scene, &v).map_err(|e| anyhow!("{name}: {e:#}"))
}

pub fn apply_value(scene: &mut Scene, v: &Value) -> Result<()> {
    let obj = v
        .as_object()
        .ok_or_else(|| anyhow!("the lights file must be a JSON object"))?;
    for k in obj.keys() {
        if !["ambient", "lights", "texel_density"].contains(&k.as_str()) {
            bail!("unknown key '{k}' (known: ambient, lights, texel_density)");
        }
    }
    if let Some(a) = obj.get("ambient") {
        scene.ambient = Some(rgb_of(a, "lights file", "ambient")?);
    }
    if let Some(t) = obj.get("texel_density") {
        match t.as_f64() {
            Some(x) if x > 0.0 && x.is_finite() => scene.texel_density = Some(x as f32),
            _ => bail!("texel_density must be a positive number"),
        }
    }
    let lights = match obj.get("lights") {
        None => return Ok(()),
        Some(Value::Array(a)) => a,
        Some(_) => bail!("'lights' must be an array"),
    };
    for (i, l) in lights.iter().enumerate() {
        let what = format!("lights[{i}]");
        let kind = l.get("type").and_then(Value::as_str).unwrap_or("");
        // Given in the file's world space; the scene's coordinates are relative to its origin.
        let position = match l.get("position") {
            Some(p) => {
                let p = vec3_of(p, &what, "position")?;
                (glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - scene.origin).as_vec3()
            }
            None if kind == "directional" => Vec3::ZERO,
            None => bail!("{what}: a {kind} light needs a position"),
        };
        let direction = match l.get("direction") {
            Some(d) => {
                let d = Vec3::from(vec3_of(d, &what, "direction")?);
                if d.length() < 1e-12 {
                    bail!("{what}: direction must not be zero");
                }
                d.normalize()
            }
            None if kind == "point" => Vec3::NEG_Z,
            None => bail!("{what}: a {kind} light needs a direction"),
        };
        let light = parse_light(l, &what, position, direction, &mut scene.warnings)?;
        scene.lights.push(light);
    }
    Ok(())
}
