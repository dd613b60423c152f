//! Every WGSL entry point has a CPU twin of the same name in src/gpu (the oracle the GPU tests
//! hold it to), or is listed here with the reason it has none: a step of a counting sort or a
//! loop counter checked as part of a larger twin, or a copy with no arithmetic.

use pipeflow::gpu::kernels::{F64_SHADERS, SHADERS};
use std::path::Path;

/// Entry points without a same-named twin, and why.
const NO_TWIN: &[(&str, &str)] = &[
    ("grid_clear", "a step of the contact grid's counting sort: the `grid` twin checks the sort whole"),
    ("grid_count", "a step of the contact grid's counting sort: the `grid` twin checks the sort whole"),
    ("grid_fill", "a step of the contact grid's counting sort: the `grid` twin checks the sort whole"),
    ("grid_sort", "a step of the contact grid's counting sort: the `grid` twin checks the sort whole"),
    ("constraints_fill", "the second pass of the constraint build: `constraints_count` and `constraints` check both"),
    ("adjacency_clear", "a step of the particles' adjacency counting sort: the `adjacency` twin checks it whole"),
    ("adjacency_count", "a step of the particles' adjacency counting sort: the `adjacency` twin checks it whole"),
    ("adjacency_fill", "a step of the particles' adjacency counting sort: the `adjacency` twin checks it whole"),
    ("adjacency_sort", "a step of the particles' adjacency counting sort: the `adjacency` twin checks it whole"),
    ("contact_bound", "the Gershgorin row sums that `contact_setup`'s twin folds into its step ρ"),
    ("rigid_clear", "a step of the rigid parts' counting sort: the `rigid_lists` twin checks it whole"),
    ("rigid_count_parts", "a step of the rigid parts' counting sort: the `rigid_lists` twin checks it whole"),
    ("rigid_fill_parts", "a step of the rigid parts' counting sort: the `rigid_lists` twin checks it whole"),
    ("rigid_sort", "a step of the rigid parts' counting sort: the `rigid_lists` twin checks it whole"),
    ("cluster_reset", "the batched factorization's loop counter (one integer), no arithmetic on data"),
    ("cluster_advance", "the batched factorization's loop counter (one integer), no arithmetic on data"),
    ("column_totals", "copies two scan totals into the group's summary; `column_tables` tests check the tables"),
    ("tables_clear", "clears the cluster tables' buffers before `label_spread` (its twin starts from empty)"),
    ("label_init", "the first pass of `label_spread`, whose twin does both passes"),
    ("node_scatter", "places nodes in their cluster's run in any order; `cluster_order`'s twin checks the sorted result"),
    ("backflow_rebase", "copies the assembled values of the backflow entries (no arithmetic)"),
    ("refine_rebase", "copies the assembled values under the refinement's patch (no arithmetic)"),
];

fn twin_sources() -> String {
    fn walk(dir: &Path, out: &mut String) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push_str(&std::fs::read_to_string(&p).unwrap());
            }
        }
    }
    let mut s = String::new();
    walk(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src/gpu"), &mut s);
    s
}

fn has_twin(sources: &str, entry: &str) -> bool {
    sources.contains(&format!("fn {entry}(")) || sources.contains(&format!("fn {entry}<"))
}

#[test]
fn every_entry_point_has_a_twin_or_a_stated_reason() {
    let sources = twin_sources();
    let entries: Vec<&str> = SHADERS.iter().chain(&F64_SHADERS).flat_map(|(_, _, e)| e.iter().copied()).collect();
    assert!(entries.len() >= 100, "only {} entry points listed", entries.len());
    let missing: Vec<&str> = entries.iter().copied().filter(|e| !has_twin(&sources, e) && !NO_TWIN.iter().any(|(n, _)| n == e)).collect();
    assert!(missing.is_empty(), "entry points with neither a same-named twin in src/gpu nor a reason in NO_TWIN: {missing:?}");
    for (name, reason) in NO_TWIN {
        assert!(entries.contains(name), "NO_TWIN lists `{name}`, which no shader has");
        assert!(!has_twin(&sources, name), "`{name}` has a twin now: drop it from NO_TWIN");
        assert!(reason.len() > 20, "`{name}`: say why");
    }
    eprintln!("{} entry points: {} with a twin, {} with a stated reason", entries.len(), entries.len() - NO_TWIN.len(), NO_TWIN.len());
}
