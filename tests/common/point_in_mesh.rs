//! Inside tests against closed triangle meshes read from an OBJ file: a ray along +x from the
//! point crosses the surface an odd number of times when the point is inside (triangles bucketed
//! by their (y, z) bounds so that a ray meets only the few it can cross).

use std::collections::HashMap;
use std::path::Path;

type V = [f64; 3];

/// One closed surface with its triangles bucketed on a (y, z) grid.
pub struct Surface {
    pub name: String,
    tris: Vec<[V; 3]>,
    lo: V,
    hi: V,
    cell: f64,
    buckets: HashMap<(i64, i64), Vec<u32>>,
}

impl Surface {
    pub fn contains(&self, p: V) -> bool {
        if (0..3).any(|a| p[a] < self.lo[a] || p[a] > self.hi[a]) {
            return false;
        }
        let key = ((p[1] / self.cell).floor() as i64, (p[2] / self.cell).floor() as i64);
        let mut crossings = 0;
        for &t in self.buckets.get(&key).into_iter().flatten() {
            crossings += ray_x_crosses(p, &self.tris[t as usize]) as usize;
        }
        crossings % 2 == 1
    }
    pub fn bounds(&self) -> (V, V) {
        (self.lo, self.hi)
    }
}

/// Whether the ray `p + s·x̂`, `s > 0`, crosses the triangle (Möller–Trumbore).
fn ray_x_crosses(p: V, t: &[V; 3]) -> bool {
    let sub = |a: V, b: V| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: V, b: V| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let dot = |a: V, b: V| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let d = [1.0, 0.0, 0.0];
    let (e1, e2) = (sub(t[1], t[0]), sub(t[2], t[0]));
    let h = cross(d, e2);
    let a = dot(e1, h);
    if a.abs() < 1e-14 {
        return false;
    }
    let s = sub(p, t[0]);
    let u = dot(s, h) / a;
    if !(0.0..1.0).contains(&u) {
        return false;
    }
    let q = cross(s, e1);
    let v = dot(d, q) / a;
    if v < 0.0 || u + v >= 1.0 {
        return false;
    }
    dot(e2, q) / a > 0.0
}

/// The surfaces (one per `o` object) of an OBJ file.
pub fn read_obj(path: &Path) -> Vec<Surface> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut verts: Vec<V> = Vec::new();
    let mut objects: Vec<(String, Vec<[usize; 3]>)> = Vec::new();
    for line in text.lines() {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("o") => objects.push((w.next().unwrap_or("").to_string(), Vec::new())),
            Some("v") => {
                let c: Vec<f64> = w.map(|x| x.parse().unwrap()).collect();
                verts.push([c[0], c[1], c[2]]);
            }
            Some("f") => {
                let i: Vec<usize> = w.map(|x| x.split('/').next().unwrap().parse::<usize>().unwrap() - 1).collect();
                objects.last_mut().unwrap().1.push([i[0], i[1], i[2]]);
            }
            _ => {}
        }
    }
    let cell = 2.0;
    objects
        .into_iter()
        .map(|(name, faces)| {
            let tris: Vec<[V; 3]> = faces.iter().map(|f| f.map(|i| verts[i])).collect();
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            let mut buckets: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
            for (k, t) in tris.iter().enumerate() {
                let mut tlo = [f64::INFINITY; 3];
                let mut thi = [f64::NEG_INFINITY; 3];
                for v in t {
                    for a in 0..3 {
                        tlo[a] = tlo[a].min(v[a]);
                        thi[a] = thi[a].max(v[a]);
                    }
                }
                for a in 0..3 {
                    lo[a] = lo[a].min(tlo[a]);
                    hi[a] = hi[a].max(thi[a]);
                }
                for y in (tlo[1] / cell).floor() as i64..=(thi[1] / cell).floor() as i64 {
                    for z in (tlo[2] / cell).floor() as i64..=(thi[2] / cell).floor() as i64 {
                        buckets.entry((y, z)).or_default().push(k as u32);
                    }
                }
            }
            Surface { name, tris, lo, hi, cell, buckets }
        })
        .collect()
}

/// Points of a grid of spacing `h` (offset off the voxel lattice) inside both surfaces of each of
/// `pairs` (names), over the intersection of their bounding boxes.
pub fn points_in_two(surfaces: &[Surface], pairs: &[(String, String)], h: f64) -> usize {
    let by_name: HashMap<&str, &Surface> = surfaces.iter().map(|s| (s.name.as_str(), s)).collect();
    let mut count = 0;
    for (a, b) in pairs {
        let (Some(sa), Some(sb)) = (by_name.get(a.as_str()), by_name.get(b.as_str())) else { continue };
        let (ba, bb) = (sa.bounds(), sb.bounds());
        let lo: V = [0, 1, 2].map(|k| ba.0[k].max(bb.0[k]));
        let hi: V = [0, 1, 2].map(|k| ba.1[k].min(bb.1[k]));
        if (0..3).any(|k| lo[k] >= hi[k]) {
            continue;
        }
        let n: Vec<usize> = (0..3).map(|k| ((hi[k] - lo[k]) / h).ceil() as usize).collect();
        for z in 0..n[2] {
            for y in 0..n[1] {
                for x in 0..n[0] {
                    let p = [
                        lo[0] + (x as f64 + 0.377) * h,
                        lo[1] + (y as f64 + 0.413) * h,
                        lo[2] + (z as f64 + 0.291) * h,
                    ];
                    if sa.contains(p) && sb.contains(p) {
                        count += 1;
                    }
                }
            }
        }
    }
    count
}
