//! The octagon of a point set's extremes in x, y, x + y and x - y, whose inside holds no
//! convex hull vertex (Akl and Toussaint's filter), shared by the portable and AVX paths.

/// The octagon's edges, each as its start (x, y), direction (ex, ey) and tolerance: a point
/// is strictly inside when ex (p_y - a_y) - ey (p_x - a_x) exceeds the tolerance for every
/// edge. Differences first: rounding then scales with the cluster's extent, not with its
/// distance from the origin. A repeated vertex gives an edge every point passes.
pub(crate) struct OctagonEdges {
    pub(crate) edges: [[f64; 5]; 8],
}

impl OctagonEdges {
    /// None when fewer than three edges are proper or the extent is not positive.
    pub(crate) fn new(extreme: &[[f64; 2]; 8], extent: f64) -> Option<Self> {
        let mut edges = [[0.0, 0.0, 0.0, 0.0, -1.0]; 8];
        let mut proper = 0;
        for (k, edge) in edges.iter_mut().enumerate() {
            let (a, b) = (extreme[k], extreme[(k + 1) % 8]);
            if a == b {
                continue;
            }
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            *edge = [a[0], a[1], ex, ey, 1e-12 * (ex.abs() + ey.abs()) * extent];
            proper += 1;
        }
        (proper >= 3 && extent > 0.0).then_some(Self { edges })
    }

    #[inline(always)]
    pub(crate) fn inside(&self, p: &[f64; 2]) -> bool {
        self.edges.iter().fold(true, |all, e| {
            all & (e[2] * (p[1] - e[1]) - e[3] * (p[0] - e[0]) > e[4])
        })
    }
}
