//! Scene files (TOML). Parsing rejects unknown keys; validation rejects bad values before
//! anything runs, each error naming the file, the key and the problem.

mod build;
mod exact;
mod ranges;
mod schema;

pub use ranges::{key_range, short, KeyRange, KEY_RANGES};

pub use schema::*;

use crate::problem::Problem;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{file}: cannot read the scene: {problem}")]
    Read { file: String, problem: String },
    #[error("{file}: {problem}")]
    Parse { file: String, problem: String },
    #[error("{file}: key `{key}`: {problem}")]
    Invalid { file: String, key: String, problem: String },
}

/// A validated scene: the problem to solve and where its output goes.
pub struct Scene {
    pub path: PathBuf,
    pub file: SceneFile,
    pub problem: Problem,
    /// Accepted but doubtful settings, each naming the file and the key.
    pub warnings: Vec<String>,
    /// FNV-1a of the scene file's text: the identity checkpoints are matched against.
    pub text_hash: u64,
}

impl Scene {
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SceneError::Read { file: name.clone(), problem: e.to_string() })?;
        Scene::from_str(&text, path)
    }

    /// Parses and validates `text` as if read from `path` (relative mesh paths resolve there).
    pub fn from_str(text: &str, path: &Path) -> Result<Scene, SceneError> {
        let name = path.display().to_string();
        let file: SceneFile = toml::from_str(text).map_err(|e| SceneError::Parse { file: name.clone(), problem: parse_message(&e, text) })?;
        let problem = build::build(&file, path)?;
        let warnings = warnings(&problem, path);
        Ok(Scene { path: path.to_path_buf(), file, problem, warnings, text_hash: crate::checkpoint::fnv1a(text.as_bytes()) })
    }

    /// The same scene on another Gmsh file (a mesh level study), resolved like `mesh.file`.
    pub fn with_mesh_file(&self, mesh_file: &str) -> Result<Scene, SceneError> {
        let mut file = self.file.clone();
        file.mesh.file = Some(PathBuf::from(mesh_file));
        let problem = build::build(&file, &self.path)?;
        let warnings = warnings(&problem, &self.path);
        Ok(Scene { path: self.path.clone(), file, problem, warnings, text_hash: crate::checkpoint::fnv1a(format!("{:016x} mesh {mesh_file}", self.text_hash).as_bytes()) })
    }

    pub fn output_folder(&self) -> PathBuf {
        self.file.output.folder.clone()
    }
}

/// Step-scaled ε outside [EPSILON_ACCURATE_MIN, EPSILON_ACCURATE_MAX] left the stable, accurate
/// region of `pipeflow bench stability`: above it the rigidity residual exceeds 1% (1.4e-2 at
/// ε = 1e-2), below it the solves end above 1e-8 relative residual (1.8e-7 at ε = 1e-8).
pub const EPSILON_ACCURATE_MAX: f64 = 1e-3;
pub const EPSILON_ACCURATE_MIN: f64 = 1e-7;

/// A mesh coarser than R/2 cannot resolve the particles (DESIGN.md §6); a penalty outside the
/// measured accurate region is flagged.
fn warnings(p: &Problem, path: &Path) -> Vec<String> {
    let mut w = Vec::new();
    let has_bodies = !p.particles.is_empty() || !p.obstacles.is_empty();
    if has_bodies && p.epsilon > EPSILON_ACCURATE_MAX {
        w.push(format!(
            "{}: key `penalty.epsilon`: {:e} is above {EPSILON_ACCURATE_MAX:e}: the bodies are not rigid to 1% (`pipeflow bench stability` measured a rigidity residual of 1.4e-2 at 1e-2)",
            path.display(),
            p.epsilon
        ));
    }
    if has_bodies && p.epsilon < EPSILON_ACCURATE_MIN {
        w.push(format!(
            "{}: key `penalty.epsilon`: {:e} is below {EPSILON_ACCURATE_MIN:e}: round-off dominates (solves end at 1.8e-7 relative residual at 1e-8, 1.8e-5 at 1e-10)",
            path.display(),
            p.epsilon
        ));
    }
    if let Some(r) = p.particles.iter().map(|q| q.radius).reduce(f64::min) {
        let h = p.mesh.max_element_size();
        if h > 0.5 * r * (1.0 + 1e-9) {
            w.push(format!(
                "{}: key `mesh`: the mesh is too coarse for the particles: h = {h:.3e} m > R/2 = {:.3e} m (R = {r:.3e} m); rigidity and contacts will be poorly resolved",
                path.display(),
                0.5 * r
            ));
        }
    }
    w
}

fn parse_message(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().to_string();
    // A required table missing at the top level: its span is the whole file.
    if let (Some(field), Some(0)) = (msg.strip_prefix("missing field `").and_then(|m| m.strip_suffix('`')), e.span().map(|s| s.start)) {
        if ["mesh", "fluid", "time"].contains(&field) {
            return format!("the scene has no [{field}] table, which is required");
        }
    }
    let Some(span) = e.span() else { return msg };
    let start = span.start.min(text.len());
    let line = text[..start].matches('\n').count() + 1;
    // Name the key as `table.key` from the line and the last table header above it.
    let mut table = String::new();
    for l in text.lines().take(line) {
        let l = l.trim();
        if l.starts_with('[') {
            table = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
        }
    }
    let here = text.lines().nth(line - 1).unwrap_or("").trim();
    let key = match here.split_once('=') {
        Some((k, _)) if !here.starts_with('[') => {
            if table.is_empty() {
                k.trim().to_string()
            } else {
                format!("{table}.{}", k.trim())
            }
        }
        _ => table,
    };
    if key.is_empty() {
        format!("line {line}: {msg}")
    } else {
        format!("line {line}, key `{key}`: {msg}")
    }
}
