//! The view graph: every verified pair is an edge weighted by its inlier count; the initial
//! poses come from the maximum spanning tree grown from view 0 (COLMAP's and OpenMVG's
//! incremental order in its simplest form: strongest evidence first).

use iternet_core::Pose;

/// A verified relative pose between two views.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub i: usize,
    pub j: usize,
    /// `T_j_from_i`: maps points of view i's camera frame into view j's.
    pub j_from_i: Pose,
    pub weight: f64,
}

/// How the spanning tree reached a view: from `parent` over an edge of `weight`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TreeLink {
    pub parent: usize,
    pub weight: f64,
}

/// Grows the maximum spanning tree from view 0 (Prim) and chains the relative poses into
/// `T_first_from_view`. Views the tree does not reach get `None`.
pub fn spanning_tree_poses(n: usize, edges: &[Edge]) -> (Vec<Option<Pose>>, Vec<Option<TreeLink>>) {
    let mut poses: Vec<Option<Pose>> = vec![None; n];
    let mut links: Vec<Option<TreeLink>> = vec![None; n];
    if n == 0 {
        return (poses, links);
    }
    poses[0] = Some(Pose::identity());
    loop {
        let mut best: Option<(f64, usize, Pose, usize)> = None;
        for e in edges {
            // Orient the edge from a placed view to an unplaced one.
            let (from, to, to_from_from) = match (poses[e.i], poses[e.j]) {
                (Some(_), None) => (e.i, e.j, e.j_from_i),
                (None, Some(_)) => (e.j, e.i, e.j_from_i.inverse()),
                _ => continue,
            };
            if best.as_ref().is_none_or(|b| e.weight > b.0) {
                let pose = poses[from].expect("placed") * to_from_from.inverse();
                best = Some((e.weight, to, pose, from));
            }
        }
        let Some((weight, to, pose, parent)) = best else {
            break;
        };
        poses[to] = Some(pose);
        links[to] = Some(TreeLink { parent, weight });
    }
    (poses, links)
}

/// Union-find over `0..n` (path halving): the view groups below and the tracks of
/// [`crate::place`].
pub(crate) struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n).collect(),
        }
    }

    pub(crate) fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    pub(crate) fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra] = rb;
        }
    }
}

/// Another view to define the frame, when the verified pairs `links` connect a larger group of
/// views without view 0 than with it: the lowest-numbered view of the largest group (ties: the
/// lower-numbered group) and the group's size. A first photo that links to none of the others
/// would otherwise leave every view unplaced, however well the others agree among themselves.
pub fn larger_group_without_view_0(n: usize, links: &[(usize, usize)]) -> Option<(usize, usize)> {
    let mut groups = UnionFind::new(n);
    for &(i, j) in links.iter().filter(|(i, j)| *i < n && *j < n) {
        groups.union(i, j);
    }
    // Per group (by its root): its size and its lowest-numbered view.
    let mut size = vec![0usize; n];
    let mut lowest = vec![usize::MAX; n];
    for v in 0..n {
        let r = groups.find(v);
        size[r] += 1;
        lowest[r] = lowest[r].min(v);
    }
    let first = if n == 0 { 0 } else { size[groups.find(0)] };
    // The largest group; among equals the one with the lowest view.
    (0..n)
        .filter(|&r| size[r] > 0)
        .map(|r| (lowest[r], size[r]))
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
        .filter(|&(_, s)| s > first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use iternet_geometry::rigid::pose_error;

    #[test]
    fn chains_the_strongest_edges() {
        let t1 = Pose::translation(0.1, 0.0, 0.0);
        let t2 = Pose::translation(0.3, 0.1, 0.0);
        // Edges in both orientations, one weak and wrong.
        let edges = vec![
            Edge {
                i: 0,
                j: 1,
                j_from_i: t1.inverse(),
                weight: 50.0,
            },
            Edge {
                i: 2,
                j: 1,
                j_from_i: t1.inverse() * t2,
                weight: 40.0,
            },
            Edge {
                i: 0,
                j: 2,
                j_from_i: Pose::translation(5.0, 0.0, 0.0),
                weight: 10.0,
            },
        ];
        let (poses, links) = spanning_tree_poses(4, &edges);
        let (r, t) = pose_error(&poses[1].unwrap(), &t1);
        assert!(r < 1e-9 && t < 1e-9);
        let (r, t) = pose_error(&poses[2].unwrap(), &t2);
        assert!(
            r < 1e-9 && t < 1e-9,
            "view 2 went through the weak edge: {t}"
        );
        assert_eq!(links[2].unwrap().parent, 1);
        assert!(poses[3].is_none() && links[3].is_none());
    }

    #[test]
    fn a_larger_group_without_view_0_is_found() {
        let g = larger_group_without_view_0;
        // View 0 linked to one view: no other group is larger, not even an equal one.
        assert_eq!(g(4, &[(0, 1), (2, 3)]), None);
        // View 0 linked to nothing, views 1–3 to each other: view 1's group of three.
        assert_eq!(g(4, &[(1, 2), (2, 3)]), Some((1, 3)));
        assert_eq!(g(4, &[(3, 2), (2, 1)]), Some((1, 3)));
        // Two groups without view 0: the larger, then the lower-numbered.
        assert_eq!(g(6, &[(1, 2), (3, 4), (4, 5)]), Some((3, 3)));
        assert_eq!(g(5, &[(1, 2), (3, 4)]), Some((1, 2)));
        // No links, one view, none.
        assert_eq!(g(3, &[]), None);
        assert_eq!(g(1, &[]), None);
        assert_eq!(g(0, &[]), None);
    }
}
