//! Bounding-volume hierarchy over triangles, built with the binned surface-area heuristic
//! (12 bins per axis, Wald 2007), flattened depth-first, traversed with a small stack and
//! nearest-child-first ordering. Closest-hit and any-hit (shadow) queries.

use crate::scene::{P3, Triangle, V3};

/// A ray `origin + t · dir`.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: P3,
    pub dir: V3,
    inv_dir: V3,
}

impl Ray {
    pub fn new(origin: P3, dir: V3) -> Self {
        Ray {
            origin,
            dir,
            inv_dir: V3::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z),
        }
    }
}

/// A ray–triangle hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub triangle: u32,
    pub u: f32,
    pub v: f32,
}

#[derive(Debug, Clone, Copy)]
struct Aabb {
    min: V3,
    max: V3,
}

impl Aabb {
    fn empty() -> Self {
        Aabb {
            min: V3::repeat(f32::INFINITY),
            max: V3::repeat(f32::NEG_INFINITY),
        }
    }
    fn grow(&mut self, p: &V3) {
        self.min = self.min.inf(p);
        self.max = self.max.sup(p);
    }
    fn merge(&mut self, o: &Aabb) {
        self.min = self.min.inf(&o.min);
        self.max = self.max.sup(&o.max);
    }
    fn area(&self) -> f32 {
        let d = self.max - self.min;
        if d.x < 0.0 {
            return 0.0;
        }
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f32; 3],
    max: [f32; 3],
    /// Leaf: first triangle index; interior: index of the left child (right = left + 1 is
    /// not assumed; `right` is stored explicitly).
    first_or_left: u32,
    /// Leaf: number of triangles (> 0); interior: 0.
    count: u32,
    right: u32,
}

/// The hierarchy and its (reordered) triangles.
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangles in leaf order.
    pub triangles: Vec<Triangle>,
}

const BINS: usize = 12;
const MAX_LEAF: usize = 4;

impl Bvh {
    /// Builds the BVH (triangles are reordered; hits report indices into `self.triangles`).
    pub fn build(triangles: Vec<Triangle>) -> Self {
        let n = triangles.len();
        let bounds: Vec<Aabb> = triangles
            .iter()
            .map(|t| {
                let mut b = Aabb::empty();
                for v in t.vertices() {
                    b.grow(&v.coords);
                }
                b
            })
            .collect();
        let centroids: Vec<V3> = triangles.iter().map(|t| t.centroid().coords).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut nodes = Vec::with_capacity(2 * n.max(1));
        nodes.push(Node {
            min: [0.0; 3],
            max: [0.0; 3],
            first_or_left: 0,
            count: 0,
            right: 0,
        });
        if n > 0 {
            build_node(0, 0, n, &mut order, &bounds, &centroids, &mut nodes);
        }
        let triangles = order.iter().map(|&i| triangles[i as usize]).collect();
        Bvh { nodes, triangles }
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Closest hit with `t_min < t < t_max`.
    pub fn intersect(&self, ray: &Ray, t_min: f32, t_max: f32) -> Option<Hit> {
        if self.triangles.is_empty() {
            return None;
        }
        let mut best: Option<Hit> = None;
        let mut t_far = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        let mut node_idx = 0u32;
        loop {
            let node = &self.nodes[node_idx as usize];
            if node.count > 0 {
                let first = node.first_or_left as usize;
                for i in first..first + node.count as usize {
                    if let Some((t, u, v)) =
                        intersect_triangle(&self.triangles[i], ray, t_min, t_far)
                    {
                        t_far = t;
                        best = Some(Hit {
                            t,
                            triangle: i as u32,
                            u,
                            v,
                        });
                    }
                }
            } else {
                let (l, r) = (node.first_or_left, node.right);
                let tl = slab(&self.nodes[l as usize], ray, t_min, t_far);
                let tr = slab(&self.nodes[r as usize], ray, t_min, t_far);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, r) } else { (r, l) };
                        stack[sp] = far;
                        sp += 1;
                        node_idx = near;
                        continue;
                    }
                    (Some(_), None) => {
                        node_idx = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        node_idx = r;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            if sp == 0 {
                break;
            }
            sp -= 1;
            node_idx = stack[sp];
        }
        best
    }

    /// True if anything lies on the ray with `t_min < t < t_max`.
    pub fn occluded(&self, ray: &Ray, t_min: f32, t_max: f32) -> bool {
        if self.triangles.is_empty() {
            return false;
        }
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        stack[0] = 0;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if slab(node, ray, t_min, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                let first = node.first_or_left as usize;
                for i in first..first + node.count as usize {
                    if intersect_triangle(&self.triangles[i], ray, t_min, t_max).is_some() {
                        return true;
                    }
                }
            } else {
                stack[sp] = node.first_or_left;
                stack[sp + 1] = node.right;
                sp += 2;
            }
        }
        false
    }
}

#[inline]
fn slab(node: &Node, ray: &Ray, t_min: f32, t_max: f32) -> Option<f32> {
    let mut t0 = t_min;
    let mut t1 = t_max;
    for a in 0..3 {
        let inv = ray.inv_dir[a];
        let mut ta = (node.min[a] - ray.origin[a]) * inv;
        let mut tb = (node.max[a] - ray.origin[a]) * inv;
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        // NaN (0 · ∞) compares false and keeps the previous bound.
        if ta > t0 {
            t0 = ta;
        }
        if tb < t1 {
            t1 = tb;
        }
        if t0 > t1 {
            return None;
        }
    }
    Some(t0)
}

/// Möller–Trumbore; returns `(t, u, v)` for `t_min < t < t_max`.
#[inline]
pub fn intersect_triangle(
    tri: &Triangle,
    ray: &Ray,
    t_min: f32,
    t_max: f32,
) -> Option<(f32, f32, f32)> {
    let p = ray.dir.cross(&tri.e2);
    let det = tri.e1.dot(&p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = ray.origin - tri.v0;
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&tri.e1);
    let v = ray.dir.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = tri.e2.dot(&q) * inv;
    (t > t_min && t < t_max).then_some((t, u, v))
}

fn build_node(
    node_idx: usize,
    start: usize,
    end: usize,
    order: &mut [u32],
    bounds: &[Aabb],
    centroids: &[V3],
    nodes: &mut Vec<Node>,
) {
    let mut bb = Aabb::empty();
    let mut cb = Aabb::empty();
    for &i in &order[start..end] {
        bb.merge(&bounds[i as usize]);
        cb.grow(&centroids[i as usize]);
    }
    let count = end - start;
    let make_leaf = |nodes: &mut Vec<Node>| {
        nodes[node_idx] = Node {
            min: bb.min.into(),
            max: bb.max.into(),
            first_or_left: start as u32,
            count: count as u32,
            right: 0,
        };
    };
    if count <= MAX_LEAF {
        make_leaf(nodes);
        return;
    }
    // Binned SAH over the axis-aligned centroid bounds.
    let mut best: Option<(f32, usize, f32)> = None; // (cost, axis, split position)
    for axis in 0..3 {
        let (lo, hi) = (cb.min[axis], cb.max[axis]);
        if hi - lo < 1e-9 {
            continue;
        }
        let mut bin_bounds = [Aabb::empty(); BINS];
        let mut bin_count = [0usize; BINS];
        let scale = BINS as f32 / (hi - lo);
        for &i in &order[start..end] {
            let b = (((centroids[i as usize][axis] - lo) * scale) as usize).min(BINS - 1);
            bin_count[b] += 1;
            bin_bounds[b].merge(&bounds[i as usize]);
        }
        let mut left_area = [0f32; BINS];
        let mut left_count = [0usize; BINS];
        let mut acc = Aabb::empty();
        let mut n = 0;
        for b in 0..BINS - 1 {
            acc.merge(&bin_bounds[b]);
            n += bin_count[b];
            left_area[b] = acc.area();
            left_count[b] = n;
        }
        let mut acc = Aabb::empty();
        let mut n = 0;
        for b in (1..BINS).rev() {
            acc.merge(&bin_bounds[b]);
            n += bin_count[b];
            let cost = left_area[b - 1] * left_count[b - 1] as f32 + acc.area() * n as f32;
            if left_count[b - 1] > 0 && n > 0 && best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, lo + b as f32 / scale));
            }
        }
    }
    let leaf_cost = bb.area() * count as f32;
    let Some((cost, axis, split)) = best else {
        make_leaf(nodes);
        return;
    };
    if cost >= leaf_cost && count <= 16 {
        make_leaf(nodes);
        return;
    }
    // Partition.
    let slice = &mut order[start..end];
    let mut i = 0;
    let mut j = slice.len();
    while i < j {
        if centroids[slice[i] as usize][axis] < split {
            i += 1;
        } else {
            j -= 1;
            slice.swap(i, j);
        }
    }
    let mid = if i == 0 || i == slice.len() {
        slice.len() / 2
    } else {
        i
    };
    let left = nodes.len();
    nodes.push(Node {
        min: [0.0; 3],
        max: [0.0; 3],
        first_or_left: 0,
        count: 0,
        right: 0,
    });
    let right = nodes.len();
    nodes.push(nodes[left]);
    nodes[node_idx] = Node {
        min: bb.min.into(),
        max: bb.max.into(),
        first_or_left: left as u32,
        count: 0,
        right: right as u32,
    };
    build_node(left, start, start + mid, order, bounds, centroids, nodes);
    build_node(right, start + mid, end, order, bounds, centroids, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use iternet_geometry::SplitMix64;

    #[test]
    fn bvh_agrees_with_brute_force() {
        let mut rng = SplitMix64::new(11);
        let mut r = || rng.unit() as f32;
        let tris: Vec<Triangle> = (0..500)
            .map(|i| {
                let c = P3::new(r() * 10.0, r() * 10.0, r() * 10.0);
                let a = c + V3::new(r() - 0.5, r() - 0.5, r() - 0.5);
                let b = c + V3::new(r() - 0.5, r() - 0.5, r() - 0.5);
                Triangle::new(c, a, b, 0, i)
            })
            .collect();
        let bvh = Bvh::build(tris.clone());
        for _ in 0..2000 {
            let o = P3::new(r() * 10.0, r() * 10.0, r() * 10.0);
            let d = V3::new(r() - 0.5, r() - 0.5, r() - 0.5);
            let ray = Ray::new(o, d);
            let brute = tris
                .iter()
                .filter_map(|t| {
                    intersect_triangle(t, &ray, 1e-4, f32::INFINITY).map(|h| (h.0, t.instance))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let hit = bvh.intersect(&ray, 1e-4, f32::INFINITY);
            assert_eq!(
                brute.map(|b| b.1),
                hit.map(|h| bvh.triangles[h.triangle as usize].instance)
            );
            assert_eq!(brute.is_some(), bvh.occluded(&ray, 1e-4, f32::INFINITY));
        }
    }
}
