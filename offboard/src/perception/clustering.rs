//! x-y clustering: connected components of points within a tolerance that grows with range
//! from the sensor (neighbouring lidar returns spread with range), over a grid of cells.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::cells::DenseCells;
use super::kernels::{count_runs, floor_i64, larger, running_totals, scatter_runs, smaller};
use super::PerceptionConfig;
use std::collections::HashMap;

/// Largest dense clustering grid; bigger use a hash map.
const MAX_DENSE_CLUSTER_CELLS: usize = 1 << 20;
/// The x-y grid used to find cluster neighbours.
enum ClusterGrid {
    Dense(DenseGrid),
    Sparse(HashMap<(i64, i64), Vec<u32>>),
}

/// A dense grid over the crop box, cells listed in index order.
struct DenseGrid {
    dims: [usize; 2],
    /// Per cell: index in `order` of its first point (cells + 1 entries).
    start: Vec<u32>,
    /// Points grouped by cell.
    order: Vec<u32>,
    cell_of: Vec<u32>,
    /// Per cell: how many occupied cells come before it (cells + 1 entries).
    occupied_before: Vec<u32>,
    /// Occupied cells in index order.
    occupied: Vec<u32>,
    /// Per occupied cell, in the order of `occupied`.
    cell_reach: Vec<OccupiedCell>,
}

/// The union-find and the components it yields.
#[derive(Default)]
struct Components {
    parent: Vec<u32>,
    label: Vec<u32>,
    comp_of_root: Vec<u32>,
    /// Per component, where its members start in `members` (components + 1 entries).
    comp_start: Vec<u32>,
    /// Point indices grouped by component.
    members: Vec<u32>,
}

/// The clustering stage with its scratch: after warm-up it allocates nothing per point.
pub(super) struct Clustering {
    grid: ClusterGrid,
    comps: Components,
    point_tol: Vec<f64>,
    offsets: Vec<(i64, i64)>,
}

/// The points being clustered with each one's tolerance, and how far a tolerance reaches
/// in grid cells.
struct Linking<'a> {
    pts: &'a [[f64; 3]],
    ptol: &'a [f64],
    /// 1 / cell edge, nudged up.
    per_edge_up: f64,
}

impl Linking<'_> {
    /// Joins two groups (each already connected: nodes `na` and `nb` of `parent`, points
    /// `a` and `b`) if any pair links them.
    #[inline(always)]
    fn link(&self, parent: &mut [u32], na: u32, nb: u32, a: &[u32], b: &[u32]) {
        let (ra, rb) = (find(parent, na), find(parent, nb));
        if ra == rb {
            return;
        }
        for &i in a {
            let p = &self.pts[i as usize];
            let ti = self.ptol[i as usize];
            for &j in b {
                let q = &self.pts[j as usize];
                let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                let t = larger(ti, self.ptol[j as usize]);
                if dx * dx + dy * dy <= t * t {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                    return;
                }
            }
        }
    }

    /// How many cells to search around a cell whose points have tolerance up to `t`.
    /// Points of cells k apart (Chebyshev) are at least (k - 1) cell edges apart, so a
    /// tolerance t can link cells up to floor(t / edge) + 1 apart. By a product nudged up
    /// rather than a division per cell: a reach one too large only tests more cells, one too
    /// small could miss a link.
    #[inline(always)]
    fn reach(&self, t: f64) -> i64 {
        (floor_i64(t * self.per_edge_up) + 1).clamp(2, 64)
    }
}

/// Half the cells within `r` of a cell (the other half sees this one) into `out`.
fn neighbours(r: i64, out: &mut Vec<(i64, i64)>) {
    out.clear();
    if r <= 2 {
        out.extend_from_slice(&FORWARD_NEIGHBOURS);
        return;
    }
    for dx in 0..=r {
        for dy in -r..=r {
            if dx > 0 || dy > 0 {
                out.push((dx, dy));
            }
        }
    }
}

impl Clustering {
    /// The stage for `config`: a dense grid over the crop box when it is small enough.
    pub(super) fn new(config: &PerceptionConfig) -> Self {
        let tol = config.cluster_tol;
        let grid = (|| {
            if !(tol > 0.0) {
                return None;
            }
            let edge = tol * CELL_PER_TOL;
            let nx = ((config.crop_max[0] - config.crop_min[0]) / edge).floor();
            let ny = ((config.crop_max[1] - config.crop_min[1]) / edge).floor();
            if !(nx.is_finite() && ny.is_finite() && nx >= 0.0 && ny >= 0.0) {
                return None;
            }
            let dims = [nx as usize + 1, ny as usize + 1];
            let cells = dims[0].checked_mul(dims[1])?;
            (cells <= MAX_DENSE_CLUSTER_CELLS).then(|| {
                ClusterGrid::Dense(DenseGrid {
                    dims,
                    start: vec![0; cells + 1],
                    order: Vec::new(),
                    cell_of: Vec::new(),
                    occupied_before: vec![0; cells + 1],
                    occupied: Vec::new(),
                    cell_reach: Vec::new(),
                })
            })
        })()
        .unwrap_or_else(|| ClusterGrid::Sparse(HashMap::new()));
        Self {
            grid,
            comps: Components::default(),
            point_tol: Vec::new(),
            offsets: Vec::new(),
        }
    }

    /// The points (indices into the clustered slice) of component `comp`.
    pub(super) fn members(&self, comp: usize) -> &[u32] {
        let c = &self.comps;
        &c.members[c.comp_start[comp] as usize..c.comp_start[comp + 1] as usize]
    }

    /// Connected components of "x-y distance <= tolerance" over `nonfloor`, where the
    /// tolerance of two points is max(cluster_tol, cluster_tol_per_m x the farther one's range
    /// from the sensor): lidar returns spread with range. Fills `members` (grouped) and
    /// `comp_start`; returns the number of components.
    ///
    /// Grid cells have edge cluster_tol / sqrt 2, so the points of one cell are all within
    /// tolerance of each other and are joined at once (the dense grid's union-find is over
    /// its occupied cells); two nearby cells need one linking pair, and none is searched when
    /// they are joined already.
    pub(super) fn run(
        &mut self,
        config: &PerceptionConfig,
        nonfloor: &[[f64; 3]],
        sensor_xy: [f64; 2],
    ) -> usize {
        let tol = config.cluster_tol;
        let per_m = config.cluster_tol_per_m;
        self.comps.parent.clear();
        self.point_tol.clear();
        self.point_tol.extend(nonfloor.iter().map(|p| {
            let (dx, dy) = (p[0] - sensor_xy[0], p[1] - sensor_xy[1]);
            // A NaN (from a NaN sensor position) loses, as with `f64::max`.
            larger(per_m * (dx * dx + dy * dy).sqrt(), tol)
        }));
        let cell_edge = tol * CELL_PER_TOL;
        let linking = Linking {
            pts: nonfloor,
            ptol: &self.point_tol,
            per_edge_up: (1.0 + 1e-9) / cell_edge,
        };
        // One reach for the whole frame, from its largest tolerance.
        let frame_reach = linking.reach(linking.ptol.iter().copied().fold(tol, larger));
        let comps = &mut self.comps;
        match &mut self.grid {
            ClusterGrid::Dense(grid) => grid.components(
                [config.crop_min[0], config.crop_min[1]],
                tol,
                cell_edge,
                &linking,
                frame_reach,
                comps,
            ),
            ClusterGrid::Sparse(map) => sparse_components(
                map,
                cell_edge,
                &linking,
                frame_reach,
                &mut self.offsets,
                comps,
            ),
        }
    }
}

impl DenseGrid {
    /// The components over the dense grid (see [`Clustering::run`]): cells by multiplying,
    /// the union-find over the occupied cells, members grouped cell after cell.
    fn components(
        &mut self,
        crop_min: [f64; 2],
        tol: f64,
        cell_edge: f64,
        linking: &Linking,
        frame_reach: i64,
        comps: &mut Components,
    ) -> usize {
        let DenseGrid {
            dims,
            start,
            order,
            cell_of,
            occupied_before,
            occupied,
            cell_reach,
        } = self;
        let parent = &mut comps.parent;
        let [x0, y0] = crop_min;
        let [nx, ny] = *dims;
        cell_of.clear();
        // Any partition into cells no wider than the edge gives correct components, so
        // the cells are found by multiplying by the inverse edge (a few ulps off, well
        // within the 1e-9 margin of CELL_PER_TOL) and rounding q - 1/2 to nearest, in
        // floating point throughout (it vectorises): a q on a boundary k goes to cell
        // k - 1 or k, either of which holds it within one edge.
        let per_edge = 1.0 / cell_edge;
        let (x_last, y_last) = ((nx - 1) as f64, (ny - 1) as f64);
        let cell_1d = |q: f64, last: f64| {
            let k = ((q - 0.5) + DenseCells::ROUND) - DenseCells::ROUND;
            smaller(larger(k, 0.0), last)
        };
        cell_of.extend(linking.pts.iter().map(|p| {
            let cx = cell_1d((p[0] - x0) * per_edge, x_last);
            let cy = cell_1d((p[1] - y0) * per_edge, y_last);
            (cx * ny as f64 + cy) as u32
        }));
        start.iter_mut().for_each(|s| *s = 0);
        count_runs(cell_of, start);
        // Occupied cells in index order, and for every cell how many come before
        // it, so the occupied cells of a column's run of cells are one slice.
        // With the prefix sums of the counts in the same pass, the running total in
        // a register (summing in place chains every cell through a store and a load).
        // Every cell is written at the list's end, which advances only past an
        // occupied one: no branch, and no `push` bookkeeping, per cell.
        occupied.clear();
        let mut before = 0u32;
        let mut total = 0u32;
        let cells = start.len() - 1;
        occupied.resize(cells, 0);
        for (c, (count, before_c)) in start[1..]
            .iter_mut()
            .zip(&mut occupied_before[..cells])
            .enumerate()
        {
            *before_c = before;
            occupied[before as usize] = c as u32;
            before += u32::from(*count > 0);
            total += *count;
            *count = total;
        }
        occupied.truncate(before as usize);
        occupied_before[cells] = before;
        order.clear();
        order.resize(linking.pts.len(), 0);
        // Counting sort: points grouped by cell, in index order within a cell.
        let fill = &mut comps.comp_start;
        fill.clear();
        fill.extend_from_slice(&start[..start.len() - 1]);
        scatter_runs(cell_of, fill, order);
        let members = |cell: usize| &order[start[cell] as usize..start[cell + 1] as usize];
        cell_reach.clear();
        let per_row = 1.0 / ny as f64;
        // Union-find over the occupied cells (by rank), not the points: a cell's
        // points are joined already.
        parent.extend(0..occupied.len() as u32);
        for &c in occupied.iter() {
            let m = members(c as usize);
            let mut t = tol;
            let mut bounds = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for &i in m {
                let p = &linking.pts[i as usize];
                t = larger(t, linking.ptol[i as usize]);
                bounds = [
                    smaller(bounds[0], p[0]),
                    smaller(bounds[1], p[1]),
                    larger(bounds[2], p[0]),
                    larger(bounds[3], p[1]),
                ];
            }
            // The column by multiplying: an integer division per cell was a fifth of
            // this pass. (c + 1/2) / ny lies at least 1/(2 ny) from an integer, far
            // beyond the product's rounding for grids below 2^20 cells.
            let column = ((f64::from(c) + 0.5) * per_row) as i64;
            cell_reach.push(OccupiedCell {
                reach: linking.reach(t),
                tol: t,
                bounds,
                column,
                row: i64::from(c) - column * ny as i64,
            });
        }
        // Forward half of the cells within the frame's reach: the occupied cells after
        // this one up to `frame_reach` columns and rows on, one run of ranks (fewer
        // loop exits than a run per column); two cells k apart (Chebyshev) are tested
        // only if k is within the reach of one of them.
        let cells = nx * ny;
        let span = frame_reach as usize * (ny + 1);
        for (rank, &c) in occupied.iter().enumerate() {
            let c = c as usize;
            let here = members(c);
            let this = cell_reach[rank];
            let last = occupied_before[(c + span + 1).min(cells)] as usize;
            for (other, there) in cell_reach.iter().enumerate().take(last).skip(rank + 1) {
                let k = (there.column - this.column).max((there.row - this.row).abs());
                if k > this.reach.max(there.reach) {
                    continue;
                }
                // No pair can link when the two bounding boxes lie farther apart
                // than either cell's largest tolerance.
                let (b_here, b_there) = (this.bounds, there.bounds);
                let gap_x = larger(larger(b_there[0] - b_here[2], b_here[0] - b_there[2]), 0.0);
                let gap_y = larger(larger(b_there[1] - b_here[3], b_here[1] - b_there[3]), 0.0);
                let t = larger(this.tol, there.tol);
                if gap_x * gap_x + gap_y * gap_y <= t * t {
                    let there = members(occupied[other] as usize);
                    linking.link(parent, rank as u32, other as u32, here, there);
                }
            }
        }
        // Components in order of their first cell; members grouped by component,
        // cell after cell.
        let label = &mut comps.label;
        let first_of_root = &mut comps.comp_of_root;
        let components = label_components(parent, label, first_of_root);
        let comp_start = &mut comps.comp_start;
        comp_start.clear();
        comp_start.resize(components as usize + 1, 0);
        for (&c, &l) in occupied.iter().zip(label.iter()) {
            comp_start[l as usize + 1] += start[c as usize + 1] - start[c as usize];
        }
        running_totals(comp_start);
        // Reuse first_of_root as the fill cursor.
        first_of_root.clear();
        first_of_root.extend_from_slice(&comp_start[..components as usize]);
        comps.members.clear();
        comps.members.resize(linking.pts.len(), 0);
        for (&c, &l) in occupied.iter().zip(label.iter()) {
            let m = members(c as usize);
            let at = first_of_root[l as usize] as usize;
            comps.members[at..at + m.len()].copy_from_slice(m);
            first_of_root[l as usize] += m.len() as u32;
        }
        components as usize
    }
}

/// The components over the hash-map grid: its union-find is over points.
fn sparse_components(
    map: &mut HashMap<(i64, i64), Vec<u32>>,
    cell_edge: f64,
    linking: &Linking,
    frame_reach: i64,
    offsets: &mut Vec<(i64, i64)>,
    comps: &mut Components,
) -> usize {
    let parent = &mut comps.parent;
    parent.extend(0..linking.pts.len() as u32);
    map.values_mut().for_each(Vec::clear);
    let cell = |p: &[f64; 3]| (floor_i64(p[0] / cell_edge), floor_i64(p[1] / cell_edge));
    for (i, p) in linking.pts.iter().enumerate() {
        map.entry(cell(p)).or_default().push(i as u32);
    }
    for list in map.values() {
        for &j in list.iter().skip(1) {
            parent[j as usize] = list[0];
        }
    }
    neighbours(frame_reach, offsets);
    for (&(cx, cy), here) in map.iter() {
        if here.is_empty() {
            continue;
        }
        for &(dx, dy) in offsets.iter() {
            if let Some(there) = map.get(&(cx + dx, cy + dy)) {
                if !there.is_empty() {
                    linking.link(parent, here[0], there[0], here, there);
                }
            }
        }
    }
    // The hash-map grid's union-find is over points: label components in order of their
    // first point, then group members by label.
    let components = label_components(&mut comps.parent, &mut comps.label, &mut comps.comp_of_root);
    comps.comp_start.clear();
    comps.comp_start.resize(components as usize + 1, 0);
    count_runs(&comps.label, &mut comps.comp_start);
    running_totals(&mut comps.comp_start);
    comps.members.clear();
    comps.members.resize(linking.pts.len(), 0);
    // Reuse comp_of_root as the fill cursor.
    comps.comp_of_root.clear();
    comps
        .comp_of_root
        .extend_from_slice(&comps.comp_start[..components as usize]);
    scatter_runs(&comps.label, &mut comps.comp_of_root, &mut comps.members);
    components as usize
}

/// An occupied clustering cell: how many cells away its points can link, their largest
/// tolerance, their x-y bounding box (min x, min y, max x, max y), and where the cell is.
#[derive(Clone, Copy, Debug)]
struct OccupiedCell {
    reach: i64,
    tol: f64,
    bounds: [f64; 4],
    column: i64,
    row: i64,
}

/// Clustering cell edge over tolerance: below 1/sqrt 2, so a cell's diagonal is within tol.
const CELL_PER_TOL: f64 = std::f64::consts::FRAC_1_SQRT_2 * (1.0 - 1e-9);

/// Half of the 24 cells within two of a cell (the other half sees this one).
const FORWARD_NEIGHBOURS: [(i64, i64); 12] = [
    (1, -2),
    (1, -1),
    (1, 0),
    (1, 1),
    (1, 2),
    (2, -2),
    (2, -1),
    (2, 0),
    (2, 1),
    (2, 2),
    (0, 1),
    (0, 2),
];

/// Labels every node of the union-find `parent` with its component, components numbered in
/// order of their first node; returns how many. `first_of_root` is scratch (ends holding
/// each root's label).
fn label_components(parent: &mut [u32], label: &mut Vec<u32>, first_of_root: &mut Vec<u32>) -> u32 {
    let nodes = parent.len();
    label.clear();
    first_of_root.clear();
    first_of_root.resize(nodes, u32::MAX);
    let mut components = 0u32;
    for node in 0..nodes {
        let r = find(parent, node as u32) as usize;
        if first_of_root[r] == u32::MAX {
            first_of_root[r] = components;
            components += 1;
        }
        label.push(first_of_root[r]);
    }
    components
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::floor::SplitMix64;
    use crate::perception::{perceive, Pipeline};

    fn clusters_of(points: &[[f64; 3]], cfg: &PerceptionConfig) -> Vec<usize> {
        let cfg = PerceptionConfig {
            voxel_leaf: 0.0,
            min_cluster: 1,
            outlier_k: 0.0,
            ..cfg.clone()
        };
        let mut sizes: Vec<usize> = perceive(points, &cfg)
            .clusters
            .iter()
            .map(|c| c.n)
            .collect();
        sizes.sort_unstable();
        sizes
    }

    #[test]
    fn clustering_joins_within_tolerance_only() {
        let fixed = PerceptionConfig {
            cluster_tol_per_m: 0.0,
            ..PerceptionConfig::default()
        };
        // A chain 0.1 m apart is one cluster; 0.7 m further is another.
        let mut pts: Vec<[f64; 3]> = (0..5).map(|i| [0.5 + 0.1 * i as f64, 0.0, 0.5]).collect();
        pts.push([1.6, 0.0, 0.5]);
        assert_eq!(clusters_of(&pts, &fixed), vec![1, 5]);
        // Exactly the tolerance apart still joins (binary fractions keep it exact).
        let exact = [[1.0, 0.0, 0.5], [1.125, 0.0, 0.5]];
        let tol = PerceptionConfig {
            cluster_tol: 0.125,
            ..fixed.clone()
        };
        assert_eq!(clusters_of(&exact, &tol), vec![2]);
        // Diagonal neighbours two cells away are found too.
        let diag = [[1.0, 0.0, 0.5], [1.1, 0.11, 0.5]];
        assert_eq!(clusters_of(&diag, &fixed), vec![2]);
    }

    #[test]
    fn a_nan_sensor_position_falls_back_to_the_fixed_tolerance() {
        let pts: Vec<[f64; 3]> = (0..40)
            .map(|i| [1.0 + 0.07 * f64::from(i % 8), 0.2 * f64::from(i / 8), 0.5])
            .collect();
        let sizes = |cfg: &PerceptionConfig, sensor: [f64; 2]| {
            let mut s: Vec<usize> = Pipeline::new(cfg.clone())
                .process(&pts, sensor)
                .clusters
                .iter()
                .map(|c| c.n)
                .collect();
            s.sort_unstable();
            s
        };
        let cfg = PerceptionConfig {
            voxel_leaf: 0.0,
            min_cluster: 1,
            outlier_k: 0.0,
            ..PerceptionConfig::default()
        };
        let fixed = PerceptionConfig {
            cluster_tol_per_m: 0.0,
            ..cfg.clone()
        };
        let nan = sizes(&cfg, [f64::NAN, f64::NAN]);
        assert_eq!(nan, sizes(&fixed, [0.0, 0.0]));
        assert_eq!(nan.iter().sum::<usize>(), 40);
    }

    #[test]
    fn the_tolerance_grows_with_range() {
        let cfg = PerceptionConfig::default();
        // 0.3 m apart: separate at 1 m (tolerance 0.15), joined at 3.5 m (0.42).
        let near = [[1.0, 0.0, 0.5], [1.0, 0.3, 0.5]];
        let far = [[3.5, 0.0, 0.5], [3.5, 0.3, 0.5]];
        assert_eq!(clusters_of(&near, &cfg), vec![1, 1]);
        assert_eq!(clusters_of(&far, &cfg), vec![2]);
        // Whatever the grid, a brute-force check agrees on random scatters.
        let mut rng = SplitMix64(11);
        let mut u = move || (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
        for _ in 0..20 {
            let pts: Vec<[f64; 3]> = (0..150)
                .map(|_| [-1.9 + 5.8 * u(), -2.4 + 4.8 * u(), 0.5])
                .collect();
            let t = |p: &[f64; 3]| {
                cfg.cluster_tol
                    .max(cfg.cluster_tol_per_m * p[0].hypot(p[1]))
            };
            let mut parent: Vec<usize> = (0..pts.len()).collect();
            fn root(p: &mut [usize], mut i: usize) -> usize {
                while p[i] != i {
                    i = p[i];
                }
                i
            }
            for i in 0..pts.len() {
                for j in i + 1..pts.len() {
                    let d = (pts[i][0] - pts[j][0]).hypot(pts[i][1] - pts[j][1]);
                    if d <= t(&pts[i]).max(t(&pts[j])) {
                        let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
            let mut sizes = std::collections::HashMap::new();
            for i in 0..pts.len() {
                *sizes.entry(root(&mut parent, i)).or_insert(0usize) += 1;
            }
            let mut brute: Vec<usize> = sizes.into_values().collect();
            brute.sort_unstable();
            assert_eq!(clusters_of(&pts, &cfg), brute);
            // A crop box too big for the dense grid clusters through the hash map.
            let sparse = PerceptionConfig {
                crop_min: [-1e4, -1e4, -0.2],
                crop_max: [1e4, 1e4, 1.8],
                ..cfg.clone()
            };
            assert!(matches!(
                Clustering::new(&sparse).grid,
                ClusterGrid::Sparse(_)
            ));
            assert_eq!(clusters_of(&pts, &sparse), brute);
        }
    }
}
