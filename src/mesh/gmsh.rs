//! Gmsh MSH 4.1 ASCII import. Physical groups of curves are mapped to boundary roles by name;
//! every boundary edge of the triangulation must carry a role.

use super::{BoundaryEdge, Mesh, Role};
use anyhow::{anyhow, bail, Context, Result};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

/// Reads `path`; `groups` maps each role to the physical-group names that carry it.
pub fn read_gmsh(path: &Path, groups: &BTreeMap<Role, Vec<String>>) -> Result<Mesh> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the Gmsh file", path.display()))?;
    parse(&text, groups).map_err(|e| anyhow!("{}: {e}", path.display()))
}

struct Tokens<'a> {
    lines: Vec<(usize, &'a str)>,
    at: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Self {
        let lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty()).collect();
        Tokens { lines, at: 0 }
    }
    fn line(&mut self) -> Result<(usize, &'a str)> {
        let l = *self.lines.get(self.at).ok_or_else(|| anyhow!("unexpected end of file"))?;
        self.at += 1;
        Ok(l)
    }
    fn numbers<T: std::str::FromStr>(&mut self) -> Result<(usize, Vec<T>)> {
        let (n, l) = self.line()?;
        let v = l.split_whitespace().map(|w| w.parse::<T>().map_err(|_| anyhow!("line {n}: `{w}` is not a number"))).collect::<Result<Vec<T>>>()?;
        Ok((n, v))
    }
    /// A block's item count from line `n`, no more than the lines left (one per item at least).
    fn count(&self, v: i64, n: usize, what: &str) -> Result<usize> {
        let left = self.lines.len() - self.at;
        match usize::try_from(v) {
            Ok(c) if c <= left => Ok(c),
            _ => bail!("line {n}: a block of {v} {what}, but {left} lines follow"),
        }
    }
    fn expect(&mut self, tag: &str) -> Result<()> {
        let (n, l) = self.line()?;
        if l != tag {
            bail!("line {n}: expected `{tag}`, found `{l}`");
        }
        Ok(())
    }
}

fn need<T: Copy>(v: &[T], k: usize, line: usize) -> Result<T> {
    v.get(k).copied().ok_or_else(|| anyhow!("line {line}: too few fields"))
}

fn parse(text: &str, groups: &BTreeMap<Role, Vec<String>>) -> Result<Mesh> {
    let mut tk = Tokens::new(text);
    let mut names: HashMap<(i64, i64), String> = HashMap::new();
    let mut curve_phys: HashMap<i64, Vec<i64>> = HashMap::new();
    let mut node_index: HashMap<i64, usize> = HashMap::new();
    let mut points: Vec<[f64; 2]> = Vec::new();
    // Each node's tag and the line it was read from.
    let mut node_origin: Vec<(i64, usize)> = Vec::new();
    let mut triangles: Vec<[usize; 3]> = Vec::new();
    let mut lines: Vec<([i64; 2], i64)> = Vec::new();
    let mut saw_format = false;
    while tk.at < tk.lines.len() {
        let (n, section) = tk.line()?;
        match section {
            "$MeshFormat" => {
                let (n, l) = tk.line()?;
                let f: Vec<&str> = l.split_whitespace().collect();
                if f.first() != Some(&"4.1") || f.get(1) != Some(&"0") {
                    bail!("line {n}: only MSH 4.1 ASCII is supported, found `{l}`");
                }
                saw_format = true;
                tk.expect("$EndMeshFormat")?;
            }
            "$PhysicalNames" => {
                let (n0, c) = tk.numbers::<usize>()?;
                for _ in 0..need(&c, 0, n0)? {
                    let (n, l) = tk.line()?;
                    let mut it = l.splitn(3, char::is_whitespace);
                    let dim: i64 = it.next().and_then(|w| w.parse().ok()).ok_or_else(|| anyhow!("line {n}: bad physical name"))?;
                    let tag: i64 = it.next().and_then(|w| w.parse().ok()).ok_or_else(|| anyhow!("line {n}: bad physical name"))?;
                    let name = it.next().unwrap_or("").trim().trim_matches('"').to_string();
                    names.insert((dim, tag), name);
                }
                tk.expect("$EndPhysicalNames")?;
            }
            "$Entities" => {
                let (n0, c) = tk.numbers::<usize>()?;
                let counts = [need(&c, 0, n0)?, need(&c, 1, n0)?, need(&c, 2, n0)?, need(&c, 3, n0)?];
                for _ in 0..counts[0] {
                    tk.line()?;
                }
                for _ in 0..counts[1] {
                    let (n, v) = tk.numbers::<f64>()?;
                    let tag = need(&v, 0, n)? as i64;
                    let np = need(&v, 7, n)? as usize;
                    let phys = (0..np).map(|k| need(&v, 8 + k, n).map(|x| x as i64)).collect::<Result<Vec<_>>>()?;
                    curve_phys.insert(tag, phys);
                }
                for _ in 0..counts[2] + counts[3] {
                    tk.line()?;
                }
                tk.expect("$EndEntities")?;
            }
            "$Nodes" => {
                let (n0, c) = tk.numbers::<usize>()?;
                for _ in 0..need(&c, 0, n0)? {
                    let (n, b) = tk.numbers::<i64>()?;
                    let parametric = need(&b, 2, n)? != 0;
                    let count = tk.count(need(&b, 3, n)?, n, "nodes")?;
                    let mut tags = Vec::with_capacity(count);
                    for _ in 0..count {
                        let (n, t) = tk.numbers::<i64>()?;
                        tags.push(need(&t, 0, n)?);
                    }
                    for tag in tags {
                        let (n, x) = tk.numbers::<f64>()?;
                        if x.len() < 3 || (parametric && x.len() < 4) {
                            bail!("line {n}: a node needs x y z");
                        }
                        if !(x[0].is_finite() && x[1].is_finite()) {
                            bail!("line {n}: a node's coordinates must be finite, got {} {}", x[0], x[1]);
                        }
                        node_index.insert(tag, points.len());
                        points.push([x[0], x[1]]);
                        node_origin.push((tag, n));
                    }
                }
                tk.expect("$EndNodes")?;
            }
            "$Elements" => {
                let (n0, c) = tk.numbers::<usize>()?;
                for _ in 0..need(&c, 0, n0)? {
                    let (n, b) = tk.numbers::<i64>()?;
                    let (dim, entity, kind, count) = (need(&b, 0, n)?, need(&b, 1, n)?, need(&b, 2, n)?, tk.count(need(&b, 3, n)?, n, "elements")?);
                    for _ in 0..count {
                        let (n, e) = tk.numbers::<i64>()?;
                        match kind {
                            1 => lines.push(([need(&e, 1, n)?, need(&e, 2, n)?], entity)),
                            2 => {
                                let t = [node(&node_index, need(&e, 1, n)?, n)?, node(&node_index, need(&e, 2, n)?, n)?, node(&node_index, need(&e, 3, n)?, n)?];
                                let edge2 = (0..3)
                                    .map(|k| {
                                        let (a, b) = (points[t[k]], points[t[(k + 1) % 3]]);
                                        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
                                    })
                                    .fold(0.0, f64::max);
                                if !(super::signed_area(&points, t).abs() > 1e-12 * edge2) {
                                    bail!("line {n}: triangle {} has zero area (its nodes are collinear or repeated)", e[0]);
                                }
                                triangles.push(t);
                            }
                            15 => {}
                            _ => bail!("line {n}: element type {kind} (dimension {dim}) is not supported; mesh with first-order triangles"),
                        }
                    }
                }
                tk.expect("$EndElements")?;
            }
            s if s.starts_with('$') => {
                let end = format!("$End{}", &s[1..]);
                while tk.line()?.1 != end {}
            }
            other => bail!("line {n}: unexpected `{other}`"),
        }
    }
    if !saw_format {
        bail!("no $MeshFormat section: not a Gmsh MSH file");
    }
    if triangles.is_empty() {
        bail!("the mesh has no triangles");
    }
    // A node no triangle uses has no row in the finite element system.
    let mut used = vec![false; points.len()];
    triangles.iter().flatten().for_each(|&v| used[v] = true);
    let unused: Vec<usize> = (0..points.len()).filter(|&v| !used[v]).collect();
    if let Some(&first) = unused.first() {
        let (tag, line) = node_origin[first];
        bail!("line {line}: node {tag} belongs to no triangle ({} such nodes); remove unused nodes from the mesh (Gmsh: save without `Mesh.SaveAll`)", unused.len());
    }
    let role_of_name: HashMap<&str, Role> = groups.iter().flat_map(|(r, ns)| ns.iter().map(move |n| (n.as_str(), *r))).collect();
    for (role, ns) in groups {
        for name in ns {
            if !names.iter().any(|((d, _), v)| *d == 1 && v == name) {
                let known: Vec<&str> = names.iter().filter(|((d, _), _)| *d == 1).map(|(_, v)| v.as_str()).collect();
                bail!("physical group `{name}` (for {}) is not in the mesh; its curve groups are {known:?}", role.name());
            }
        }
    }
    let mut boundary = Vec::new();
    for (v, entity) in &lines {
        let phys = curve_phys.get(entity).cloned().unwrap_or_default();
        let role = phys.iter().filter_map(|t| names.get(&(1, *t))).find_map(|name| role_of_name.get(name.as_str()).copied());
        if let Some(role) = role {
            let line = 0;
            boundary.push(BoundaryEdge { v: [node(&node_index, v[0], line)?, node(&node_index, v[1], line)?], role });
        }
    }
    let tagged: HashSet<[usize; 2]> = boundary.iter().map(|e| sorted(e.v)).collect();
    let mut count: HashMap<[usize; 2], u32> = HashMap::new();
    for t in &triangles {
        for k in 0..3 {
            *count.entry(sorted([t[k], t[(k + 1) % 3]])).or_default() += 1;
        }
    }
    let untagged = count.iter().filter(|(e, c)| **c == 1 && !tagged.contains(*e)).count();
    if untagged > 0 {
        bail!("{untagged} boundary edges belong to no physical group named in the scene's mesh.groups");
    }
    Ok(Mesh::new(points, triangles, boundary, "gmsh".into()))
}

fn node(index: &HashMap<i64, usize>, tag: i64, line: usize) -> Result<usize> {
    index.get(&tag).copied().ok_or_else(|| anyhow!("line {line}: node {tag} is not defined"))
}

fn sorted(v: [usize; 2]) -> [usize; 2] {
    if v[0] < v[1] {
        v
    } else {
        [v[1], v[0]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One triangle on three nodes, the third at `third`, in a node block of `count`.
    fn one_triangle(third: &str, count: &str) -> String {
        format!("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 3 1 3\n2 1 0 {count}\n1\n2\n3\n0 0 0\n1 0 0\n{third} 0\n$EndNodes\n$Elements\n1 1 1 1\n2 1 2 1\n1 1 2 3\n$EndElements\n")
    }

    fn error(text: &str) -> String {
        format!("{:#}", parse(text, &BTreeMap::new()).expect_err("the bad mesh was accepted"))
    }

    #[test]
    fn a_good_triangle_gets_as_far_as_its_boundary() {
        // Its edges belong to no physical group: the parse itself went through.
        assert!(error(&one_triangle("0 1", "3")).contains("boundary edges belong to no physical group"));
    }

    #[test]
    fn bad_counts_coordinates_and_triangles_are_errors_with_their_line() {
        assert!(error(&one_triangle("0 1", "-1")).contains("line 6: a block of -1 nodes"));
        assert!(error(&one_triangle("0 1", "1000000000000")).contains("line 6: a block of 1000000000000 nodes"));
        assert!(error(&one_triangle("nan 1", "3")).contains("line 12: a node's coordinates must be finite"));
        assert!(error(&one_triangle("2 0", "3")).contains("line 17: triangle 1 has zero area"));
    }

    #[test]
    fn a_node_no_triangle_uses_is_refused_with_its_line() {
        // Four nodes, one triangle on the first three: node 4 (line 14) has no row to solve.
        let text = "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 4 1 4\n2 1 0 4\n1\n2\n3\n4\n0 0 0\n1 0 0\n0 1 0\n5 5 0\n$EndNodes\n$Elements\n1 1 1 1\n2 1 2 1\n1 1 2 3\n$EndElements\n";
        let e = error(text);
        assert!(e.contains("line 14: node 4 belongs to no triangle (1 such nodes)"), "{e}");
    }
}
