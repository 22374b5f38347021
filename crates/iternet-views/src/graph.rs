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
}
