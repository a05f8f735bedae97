//! The local map: a rolling grid of occupied cells in the odometry frame, marked by returns
//! in the obstacle band and freed only by rays seen to pass below what a cell held.
//!
//! Each frame is summarised per bearing from the lidar: the nearest return in the band
//! (what shadows everything behind it), and per range bin the lowest ray that reached it.
//! An occupied cell is freed when no return in the band lies at or before it on its
//! bearings and a ray that went on beyond it passed below its top: the space it held was
//! seen empty. A cell no such ray reaches (the blind zone, a shadow, out of range) keeps
//! what it holds, however long; instead, its barrier grows with odometry drift, from when
//! its surface was last seen in place (a return in it, or its rays ending at its range).

use crate::angle::sector_of;
use crate::config::MapConfig;
use crate::returns::{chunk_geometry, ChunkGeometry, FrameGeometry, CHUNK, RANGE_BINS};
use nalgebra::{Isometry2, Point2, Vector2};

/// Cells hit within this long count as in view now (a spinning lidar's returns fall on a
/// surface's cells in turns), seconds.
const RECENT_S: f64 = 0.15;

/// The eight neighbours of a cell.
const NEIGHBOURS: [(i64, i64); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// A cell's place is the mean of about this many of its newest returns.
const RETURNS_AVERAGED: u16 = 16;

/// How far back a cell's being seen free counts as evidence that something came into it,
/// seconds: long enough for a person at 0.3 m/s to move beyond the range tolerance.
const SEEN_FREE_LAG_S: f64 = 0.5;

/// One earlier frame's nearest return per sector, and where the lidar stood.
#[derive(Clone, Debug)]
struct EarlierView {
    stamp_s: f64,
    block: Vec<f32>,
    base_from_odom: Isometry2<f64>,
    lidar: Vector2<f64>,
}

/// A cell: free when `top_m` is 0.
#[derive(Clone, Copy, Debug, Default)]
struct Cell {
    /// Where its returns lie, odometry frame, relative to its centre, metres: their mean,
    /// the newest [`RETURNS_AVERAGED`] weighing most (the barrier sits there, not at the
    /// centre: a wall face on a cell's edge is on the edge).
    at: [f32; 2],
    /// Returns taken into `at`, at most [`RETURNS_AVERAGED`].
    hits: u16,
    /// Highest return in the band this cell held, metres above the base.
    top_m: f32,
    /// Highest return in it in the frame `frame`, metres.
    frame_top_m: f32,
    /// The last frame a return fell in it (the map's frame count).
    frame: u64,
    /// When a return last fell in it, seconds (robot clock).
    seen_s: f64,
    /// When its surface was last seen in place: a return in it, or on its rays at its
    /// range (within the range tolerance), seconds. It grows for odometry drift from then.
    placed_s: f64,
    /// When it became occupied, seconds.
    first_s: f64,
    /// Whether the frame before it became occupied saw through it (see [`MapDisc`]).
    into_free: bool,
}

/// One cell's returns in one frame.
#[derive(Clone, Copy, Debug)]
struct Mark {
    gx: i64,
    gy: i64,
    /// Highest return, metres above the base.
    z: f32,
    /// Sum of the returns' odometry x-y less the cell's centre, metres.
    sum: [f64; 2],
    count: u16,
}

/// An occupied cell's place: its slot in the ring and its global cell coordinates.
#[derive(Clone, Copy, Debug)]
struct Occupied {
    slot: u32,
    gx: i32,
    gy: i32,
}

/// A kept obstacle as a barrier sees it: a disc covering one occupied cell, odometry frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapDisc {
    /// Where the cell's returns lie (their mean), odometry frame: the barrier sits where
    /// the surface was seen, not at the cell's centre.
    pub centre_odom: Point2<f64>,
    /// Its drift growth since its surface was last seen in place (a return in it, or its
    /// rays ending at its range), metres (0 for a surface in view).
    pub radius_m: f64,
    /// Its drift growth since a return last fell in it, metres: what it may hold by now had
    /// its surface not been seen since.
    pub unhit_radius_m: f64,
    /// Seconds since a return last fell in the cell.
    pub age_s: f64,
    /// Seconds since the cell became occupied.
    pub held_s: f64,
    /// Whether it became occupied where the frame before had seen free space (rays passed
    /// it and beyond): something came into it, a person walking in, not more of a surface
    /// coming into view.
    pub into_free: bool,
}

impl MapDisc {
    /// Whether it is part of a surface the map has held a while, not somewhere something
    /// walked into ([`MapDisc::into_free`]): a wall seen edge on is not hit every frame,
    /// but it is still there.
    pub fn is_surface(&self) -> bool {
        !self.into_free && self.held_s >= SURFACE_HELD_S
    }
}

/// A cell held this long that nothing walked into is part of a surface, seconds.
pub const SURFACE_HELD_S: f64 = 1.0;

/// What the map has done, since it was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MapStats {
    /// Frames taken.
    pub frames: u64,
    /// Returns skipped as not finite.
    pub non_finite: u64,
    /// Cells freed by rays.
    pub cleared: u64,
    /// Cells forgotten because they left the window.
    pub forgotten: u64,
}

/// The map of one robot.
#[derive(Clone, Debug)]
pub struct LocalMap {
    config: MapConfig,
    /// Cells per side.
    n: usize,
    cells: Vec<Cell>,
    occupied: Vec<Occupied>,
    /// Global coordinates of the window's lower-left cell.
    window: [i64; 2],
    /// Per ray sector: nearest return in the band, metres.
    block: Vec<f32>,
    /// Per ray sector: (z - lidar z) / range of that nearest return: where its ray passed
    /// every range before it.
    block_slope: Vec<f32>,
    /// Recent frames' `block`s, oldest first, each with its stamp, base-from-odometry pose
    /// and lidar x-y: what was seen free a moment ago (see [`SEEN_FREE_LAG_S`]).
    earlier: std::collections::VecDeque<EarlierView>,
    /// Per ray sector and range bin: lowest (z - lidar z) / range of the returns there, then
    /// the minimum over that bin and every bin beyond.
    slope: Vec<f32>,
    /// This frame's marks: global cell, height, and the sum and count of its returns'
    /// odometry x-y (relative to the cell's centre).
    marks: Vec<Mark>,
    /// The slots this frame's marks fell in, each once.
    touched: Vec<(u32, i64, i64)>,
    /// Scratch: one chunk of returns' geometry (boxed: 10 KB).
    chunk: Box<ChunkGeometry>,
    stats: MapStats,
}

impl LocalMap {
    /// An empty map (settings as given; check them with [`MapConfig::validate`] first).
    pub fn new(config: MapConfig) -> Self {
        let n = config.cells_per_side();
        let sectors = config.ray_sectors.max(4);
        Self {
            config,
            n,
            cells: vec![Cell::default(); n * n],
            occupied: Vec::new(),
            window: [i64::MIN / 4, i64::MIN / 4],
            block: vec![f32::INFINITY; sectors],
            block_slope: vec![f32::INFINITY; sectors],
            earlier: std::collections::VecDeque::new(),
            slope: vec![f32::INFINITY; sectors * RANGE_BINS],
            marks: Vec::new(),
            touched: Vec::new(),
            chunk: Box::default(),
            stats: MapStats::default(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &MapConfig {
        &self.config
    }

    /// Counters.
    pub fn stats(&self) -> MapStats {
        self.stats
    }

    /// Occupied cells now.
    pub fn len(&self) -> usize {
        self.occupied.len()
    }

    /// Whether no cell is occupied.
    pub fn is_empty(&self) -> bool {
        self.occupied.is_empty()
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        for o in self.occupied.drain(..) {
            self.cells[o.slot as usize] = Cell::default();
        }
    }

    fn cell_of(&self, x: f64, y: f64) -> (i64, i64) {
        let inv = 1.0 / self.config.resolution_m;
        ((x * inv).floor() as i64, (y * inv).floor() as i64)
    }

    fn slot_of(&self, gx: i64, gy: i64) -> Option<usize> {
        let n = self.n as i64;
        let (ix, iy) = (gx - self.window[0], gy - self.window[1]);
        ((0..n).contains(&ix) && (0..n).contains(&iy))
            .then(|| (gx.rem_euclid(n) + n * gy.rem_euclid(n)) as usize)
    }

    /// Where the returns of the cell at (gx, gy) lie, odometry frame.
    fn returns_of(&self, gx: i32, gy: i32, cell: &Cell) -> Point2<f64> {
        let c = self.centre_of(gx, gy);
        Point2::new(c.x + f64::from(cell.at[0]), c.y + f64::from(cell.at[1]))
    }

    fn centre_of(&self, gx: i32, gy: i32) -> Point2<f64> {
        let r = self.config.resolution_m;
        Point2::new((f64::from(gx) + 0.5) * r, (f64::from(gy) + 0.5) * r)
    }

    /// Moves the window to centre `robot_odom`; what falls out of it is forgotten.
    fn roll(&mut self, robot_odom: &Point2<f64>) {
        let (cx, cy) = self.cell_of(robot_odom.x, robot_odom.y);
        let half = (self.n / 2) as i64;
        let window = [cx - half, cy - half];
        if window == self.window {
            return;
        }
        self.window = window;
        let n = self.n as i64;
        let inside = |o: &Occupied| {
            let (ix, iy) = (i64::from(o.gx) - window[0], i64::from(o.gy) - window[1]);
            (0..n).contains(&ix) && (0..n).contains(&iy)
        };
        let cells = &mut self.cells;
        let mut forgotten = 0;
        self.occupied.retain(|o| {
            let keep = inside(o);
            if !keep {
                cells[o.slot as usize] = Cell::default();
                forgotten += 1;
            }
            keep
        });
        self.stats.forgotten += forgotten;
    }

    /// Takes one lidar frame: `points_base` in the base frame (metres), seen from
    /// `odom_from_base` (the pose at the frame's stamp) by a lidar at `lidar_in_base`,
    /// at `stamp_s` on the robot's clock.
    pub fn update(
        &mut self,
        points_base: &[[f64; 3]],
        odom_from_base: &Isometry2<f64>,
        lidar_in_base: [f64; 3],
        stamp_s: f64,
    ) {
        self.stats.frames += 1;
        let robot = Point2::from(odom_from_base.translation.vector);
        if !(robot.x.is_finite() && robot.y.is_finite() && stamp_s.is_finite()) {
            self.stats.non_finite += points_base.len() as u64;
            return;
        }
        self.roll(&robot);
        self.summarise(points_base, odom_from_base, lidar_in_base);
        self.free_seen_through(odom_from_base, lidar_in_base, stamp_s);
        self.apply_marks(stamp_s);
        // Keep the newest view at least the lag old, and every one since.
        let mut spare = None;
        while self
            .earlier
            .get(1)
            .is_some_and(|v| stamp_s - v.stamp_s >= SEEN_FREE_LAG_S)
        {
            spare = self.earlier.pop_front();
        }
        let mut view = spare.unwrap_or_else(|| EarlierView {
            stamp_s,
            block: Vec::new(),
            base_from_odom: Isometry2::identity(),
            lidar: Vector2::zeros(),
        });
        view.block.clear();
        view.block.extend_from_slice(&self.block);
        view.stamp_s = stamp_s;
        view.base_from_odom = odom_from_base.inverse();
        view.lidar = Vector2::new(lidar_in_base[0], lidar_in_base[1]);
        self.earlier.push_back(view);
    }

    /// Whether the rays of a view [`SEEN_FREE_LAG_S`] old passed the cell's centre and
    /// beyond, in its own sector and the one each side: it was seen free a moment ago.
    fn seen_free_before(&self, gx: i64, gy: i64, now_s: f64) -> bool {
        let Some(EarlierView {
            stamp_s,
            block,
            base_from_odom,
            lidar,
        }) = self.earlier.front()
        else {
            return false;
        };
        // NaN stamps or ranges answer no.
        let old_enough = now_s - stamp_s >= 0.5 * SEEN_FREE_LAG_S;
        if !old_enough {
            return false;
        }
        let c = &self.config;
        let rel = base_from_odom * self.centre_of(gx as i32, gy as i32) - lidar;
        let range = rel.coords.norm();
        let off_the_sensor = range >= c.resolution_m;
        if !off_the_sensor {
            return false;
        }
        let sectors = block.len();
        let s = sector_of(rel.y as f32, rel.x as f32, sectors);
        let beyond = range + c.range_tolerance_m + 0.75 * c.resolution_m;
        (0..3).all(|j| f64::from(block[(s + sectors + j - 1) % sectors]) > beyond)
    }

    /// Fills the per-sector summary and this frame's marks: the returns' geometry a chunk
    /// at a time ([`chunk_geometry`]), then the scatter into the summary and the marks.
    fn summarise(
        &mut self,
        points_base: &[[f64; 3]],
        odom_from_base: &Isometry2<f64>,
        lidar_in_base: [f64; 3],
    ) {
        let c = &self.config;
        let sectors = self.block.len();
        let geometry = FrameGeometry {
            lidar_base: lidar_in_base.map(|v| v as f32),
            odom_from_base: [
                odom_from_base.rotation.cos_angle(),
                odom_from_base.rotation.sin_angle(),
                odom_from_base.translation.vector.x,
                odom_from_base.translation.vector.y,
            ],
            cells_per_m: 1.0 / c.resolution_m,
            sectors_per_rad: sectors as f32 / std::f32::consts::TAU,
            top_sector: sectors as f32 - 0.5,
            bins_per_m: (RANGE_BINS as f64 / c.max_range_m) as f32,
            top_bin: RANGE_BINS as f32 - 0.5,
            max_range2: (c.max_range_m * c.max_range_m) as f32,
            z_min: c.z_min_for(lidar_in_base[2]) as f32,
            z_max: c.z_max_m as f32,
        };
        self.block.fill(f32::INFINITY);
        self.block_slope.fill(f32::INFINITY);
        self.slope.fill(f32::INFINITY);
        self.marks.clear();
        let mut non_finite = 0;
        let out = &mut self.chunk;
        for chunk in points_base.chunks(CHUNK) {
            chunk_geometry(&geometry, chunk, out);
            for (i, p) in chunk.iter().enumerate() {
                let k = out.key[i];
                if k < 0 {
                    let finite = p.iter().all(|v| v.is_finite());
                    non_finite += u64::from(!finite);
                    continue;
                }
                let k = k as usize;
                let s = k / RANGE_BINS;
                // Selects, not branches (whether a return is in the band flips from beam to
                // beam); plain comparisons, as both sides are numbers (f32::min tests NaN).
                let (slope, held) = (out.slope[i], self.slope[k]);
                self.slope[k] = if slope < held { slope } else { held };
                let near = if out.in_band[i] {
                    out.range[i]
                } else {
                    f32::INFINITY
                };
                let held = self.block[s];
                let nearer = near < held;
                self.block[s] = if nearer { near } else { held };
                self.block_slope[s] = if nearer { slope } else { self.block_slope[s] };
                if out.in_band[i] {
                    let [gx, gy] = out.cell[i];
                    let z = p[2] as f32;
                    let [cos, sin, tx, ty] = geometry.odom_from_base;
                    let res = c.resolution_m;
                    let at = [
                        tx + cos * p[0] - sin * p[1] - (gx as f64 + 0.5) * res,
                        ty + sin * p[0] + cos * p[1] - (gy as f64 + 0.5) * res,
                    ];
                    // Neighbouring returns of a dense lidar fall in the same cell: one mark.
                    match self.marks.last_mut() {
                        Some(last) if last.gx == gx && last.gy == gy => {
                            last.z = last.z.max(z);
                            last.sum = [last.sum[0] + at[0], last.sum[1] + at[1]];
                            last.count = last.count.saturating_add(1);
                        }
                        _ => self.marks.push(Mark {
                            gx,
                            gy,
                            z,
                            sum: at,
                            count: 1,
                        }),
                    }
                }
            }
        }
        self.stats.non_finite += non_finite;
        for row in self.slope.chunks_exact_mut(RANGE_BINS) {
            for b in (0..RANGE_BINS - 1).rev() {
                if row[b + 1] < row[b] {
                    row[b] = row[b + 1];
                }
            }
        }
    }

    /// Frees the occupied cells this frame's rays were seen to pass through; a cell whose
    /// rays end at its range is placed now (its surface is there: it stops growing).
    fn free_seen_through(
        &mut self,
        odom_from_base: &Isometry2<f64>,
        lidar_in_base: [f64; 3],
        stamp_s: f64,
    ) {
        let c = self.config;
        let sectors = self.block.len();
        let sector_rad = std::f64::consts::TAU / sectors as f64;
        // Measured from where the cell's returns lie: the range noise, not a cell.
        let tol = c.range_tolerance_m;
        let inv_bin = RANGE_BINS as f64 / c.max_range_m;
        let lz = lidar_in_base[2] as f32;
        let (margin, margin_per_m) = (
            c.clear_height_margin_m as f32,
            c.clear_height_margin_per_m as f32,
        );
        let base_from_odom = odom_from_base.inverse();
        let lidar = Vector2::new(lidar_in_base[0], lidar_in_base[1]);
        let mut cleared = 0;
        let (block, block_slope, slope, cells) =
            (&self.block, &self.block_slope, &self.slope, &mut self.cells);
        let res = c.resolution_m;
        self.occupied.retain(|o| {
            let at = cells[o.slot as usize].at;
            let returns = Point2::new(
                (f64::from(o.gx) + 0.5) * res + f64::from(at[0]),
                (f64::from(o.gy) + 0.5) * res + f64::from(at[1]),
            );
            let rel = base_from_odom * returns - lidar;
            let range = rel.coords.norm();
            // Nearer than a cell or beyond the last bin: no ray summary reaches it.
            let first_bin = ((range + tol) * inv_bin) as usize + 1;
            if range < res || first_bin >= RANGE_BINS {
                return true;
            }
            let s = sector_of(rel.y as f32, rel.x as f32, sectors);
            // The rays that can have passed through the cell: the sectors it spans (at least
            // one each side of its own). A return in the band on those or one more sector each
            // side, at or before the cell, keeps it (a wall seen at a slant comes nearer on
            // one side: rays beside the cell are no evidence).
            let k = (((0.75 * res / range) / sector_rad).ceil() as usize)
                .max(1)
                .min(sectors / 4);
            let mut lowest = f32::INFINITY;
            for j in 0..=2 * (k + 1) {
                let t = (s + sectors + j - (k + 1)) % sectors;
                let ended = f64::from(block[t]);
                if ended <= range + tol {
                    // At its range, not in front of it (what stands in front hides it).
                    if ended >= range - tol {
                        cells[o.slot as usize].placed_s = stamp_s;
                    }
                    return true;
                }
                if j >= 1 && j <= 2 * k + 1 {
                    // Rays ending in the bins beyond, and the nearest return's own ray (it
                    // ended past the cell, nearer than the bins can tell).
                    lowest = lowest
                        .min(slope[t * RANGE_BINS + first_bin])
                        .min(block_slope[t]);
                }
            }
            let cell = &mut cells[o.slot as usize];
            let crossing = lz + range as f32 * lowest;
            if crossing < cell.top_m - margin - margin_per_m * range as f32 {
                *cell = Cell::default();
                cleared += 1;
                false
            } else {
                true
            }
        });
        self.stats.cleared += cleared;
    }

    /// Frees what the map holds deep under the robot's own footprint (cells whose centres
    /// lie within `radius_m` of `robot`) and no return marked within the last instant: the
    /// robot stands there, so it is only what ran into it and went on (the lidar cannot see
    /// inside the body to free it). Returns how many cells were freed.
    pub fn forget_under(&mut self, robot: &Point2<f64>, radius_m: f64, now_s: f64) -> usize {
        self.forget_where(|centre, cell| {
            (centre - robot).norm() < radius_m && now_s - cell.seen_s > RECENT_S
        })
    }

    /// Frees every cell whose centre lies within one of `bodies` (centre, radius in metres):
    /// where other robots of the fleet stand by their odometry, which stands for their
    /// bodies (their returns there are masked, so cells there are a body as seen before it
    /// was heard of, and would stay behind as a ghost when it drives on). One pass over the
    /// map for all of them. Returns how many cells were freed.
    pub fn forget_peers(&mut self, bodies: &[(Point2<f64>, f64)]) -> usize {
        if bodies.is_empty() {
            return 0;
        }
        self.forget_where(|c, _| bodies.iter().any(|(centre, r)| (c - centre).norm() < *r))
    }

    fn forget_where(&mut self, forget: impl Fn(Point2<f64>, &Cell) -> bool) -> usize {
        let res = self.config.resolution_m;
        let cells = &mut self.cells;
        let before = self.occupied.len();
        self.occupied.retain(|o| {
            let centre = Point2::new((f64::from(o.gx) + 0.5) * res, (f64::from(o.gy) + 0.5) * res);
            let cell = &mut cells[o.slot as usize];
            let under = forget(centre, cell);
            if under {
                *cell = Cell::default();
            }
            !under
        });
        let freed = before - self.occupied.len();
        self.stats.cleared += freed as u64;
        freed
    }

    fn apply_marks(&mut self, stamp_s: f64) {
        let frame = self.stats.frames;
        let marks = std::mem::take(&mut self.marks);
        self.touched.clear();
        for &Mark {
            gx,
            gy,
            z,
            sum,
            count,
        } in &marks
        {
            let Some(slot) = self.slot_of(gx, gy) else {
                continue;
            };
            let into_free = self.cells[slot].top_m == 0.0 && self.seen_free_before(gx, gy, stamp_s);
            let cell = &mut self.cells[slot];
            if cell.frame != frame {
                cell.frame = frame;
                cell.frame_top_m = z;
                self.touched.push((slot as u32, gx, gy));
            } else if z > cell.frame_top_m {
                cell.frame_top_m = z;
            }
            if cell.top_m == 0.0 {
                self.occupied.push(Occupied {
                    slot: slot as u32,
                    gx: gx as i32,
                    gy: gy as i32,
                });
                cell.top_m = z;
                cell.first_s = stamp_s;
                cell.into_free = into_free;
                cell.hits = 0;
            } else if z > cell.top_m {
                cell.top_m = z;
            }
            cell.seen_s = stamp_s;
            // The frame's mean joins the cell's with the weight of its returns.
            let held = f64::from(cell.hits);
            let n = f64::from(count.max(1));
            let half = 0.5 * self.config.resolution_m;
            for (at, sum) in cell.at.iter_mut().zip(sum) {
                let mean = (f64::from(*at) * held + sum) / (held + n);
                *at = mean.clamp(-half, half) as f32;
            }
            cell.hits = (cell.hits.saturating_add(count)).min(RETURNS_AVERAGED);
        }
        // What a cell held is at least as tall as what its neighbours return in the same
        // frame: a corner seen only low (its upper part hidden behind the face in front of
        // it) is then freed once rays pass where that face stood.
        for &(slot, gx, gy) in &self.touched {
            let z = self.cells[slot as usize].frame_top_m;
            for (dx, dy) in NEIGHBOURS {
                if let Some(n) = self.slot_of(gx + dx, gy + dy) {
                    let cell = &mut self.cells[n];
                    if cell.top_m > 0.0 && cell.top_m < z {
                        cell.top_m = z;
                    }
                }
            }
        }
        self.marks = marks;
    }

    fn disc(&self, o: &Occupied, now_s: f64) -> MapDisc {
        let cell = &self.cells[o.slot as usize];
        let age_s = (now_s - cell.seen_s).max(0.0);
        let unplaced_s = (now_s - cell.placed_s.max(cell.seen_s)).max(0.0);
        let grown = |s: f64| (self.config.drift_mps * s).min(self.config.max_growth_m);
        MapDisc {
            centre_odom: self.returns_of(o.gx, o.gy, cell),
            radius_m: grown(unplaced_s),
            unhit_radius_m: grown(age_s),
            age_s,
            held_s: (now_s - cell.first_s).max(0.0),
            into_free: cell.into_free,
        }
    }

    /// Every occupied cell as a disc, at `now_s`.
    pub fn discs(&self, now_s: f64) -> impl Iterator<Item = MapDisc> + '_ {
        self.occupied.iter().map(move |o| self.disc(o, now_s))
    }

    /// Whether the cell holding `p` became occupied within `window_s` of `now_s` with no
    /// neighbour held longer: something that came into space seen free (a person walking
    /// in), not more of a known surface (a wall's next return).
    pub fn appeared(&self, p: &Point2<f64>, now_s: f64, window_s: f64) -> bool {
        let (gx, gy) = self.cell_of(p.x, p.y);
        let held = |gx: i64, gy: i64| {
            self.slot_of(gx, gy).and_then(|slot| {
                let c = &self.cells[slot];
                (c.top_m > 0.0).then_some(now_s - c.first_s)
            })
        };
        match held(gx, gy) {
            Some(h) if h <= window_s => NEIGHBOURS
                .iter()
                .all(|(dx, dy)| held(gx + dx, gy + dy).is_none_or(|h| h <= window_s)),
            _ => false,
        }
    }

    /// Whether the cell holding `p` (odometry frame) is occupied.
    pub fn is_occupied(&self, p: &Point2<f64>) -> bool {
        let (gx, gy) = self.cell_of(p.x, p.y);
        self.slot_of(gx, gy)
            .is_some_and(|slot| self.cells[slot].top_m > 0.0)
    }

    /// The distance from `p` to the nearest kept obstacle's edge (infinite on an empty map).
    pub fn clearance(&self, p: &Point2<f64>, now_s: f64) -> f64 {
        self.nearest_edge(p, now_s, |d| d.radius_m)
    }

    /// As [`LocalMap::clearance`], each cell grown for drift since a return last fell in
    /// it ([`MapDisc::unhit_radius_m`]): the stretch of a surface ahead of a piece sliding
    /// along it counts as there, though only seen edge on.
    pub fn unhit_clearance(&self, p: &Point2<f64>, now_s: f64) -> f64 {
        self.nearest_edge(p, now_s, |d| d.unhit_radius_m)
    }

    /// The distance from `p` to the nearest disc's edge, each disc `radius` big.
    fn nearest_edge(&self, p: &Point2<f64>, now_s: f64, radius: impl Fn(&MapDisc) -> f64) -> f64 {
        self.discs(now_s)
            .map(|d| (d.centre_odom - p).norm() - radius(&d))
            .fold(f64::INFINITY, f64::min)
    }

    /// Occupied cells whose centres lie between `inner_m` and `outer_m` of `centre`; with
    /// `recent`, only those a return fell in lately (the last 0.15 s: what is in view there
    /// now, not what is remembered) and those of a surface ([`MapDisc::is_surface`]).
    pub fn cells_in_ring(
        &self,
        centre: &Point2<f64>,
        inner_m: f64,
        outer_m: f64,
        recent: bool,
        now_s: f64,
    ) -> usize {
        self.discs(now_s)
            .filter(|d| !recent || d.age_s <= RECENT_S || d.is_surface())
            .filter(|d| {
                let r = (d.centre_odom - centre).norm();
                r > inner_m && r <= outer_m
            })
            .count()
    }

    /// The barriers round `centre` (odometry frame): in each of the configured sectors, the
    /// occupied cell whose disc comes nearest, within the configured range; cells `skip`
    /// accepts (a tracked mover's) are left out. Appends to `out`.
    pub fn nearest_per_sector(
        &self,
        centre: &Point2<f64>,
        now_s: f64,
        skip: impl Fn(&Point2<f64>) -> bool,
        out: &mut Vec<MapDisc>,
    ) {
        let sectors = self.config.constraint_sectors.max(4);
        let range = self.config.constraint_range_m;
        let mut best: Vec<Option<(f64, MapDisc)>> = vec![None; sectors];
        // No disc is larger than this: cells farther than range + it are out.
        let reach = range + self.config.resolution_m + self.config.max_growth_m;
        for o in &self.occupied {
            if (self.centre_of(o.gx, o.gy) - centre).norm_squared() > reach * reach {
                continue;
            }
            let d = self.disc(o, now_s);
            let rel = d.centre_odom - centre;
            let gap = rel.norm() - d.radius_m;
            if gap > range || skip(&d.centre_odom) {
                continue;
            }
            let s = sector_of(rel.y as f32, rel.x as f32, sectors);
            if best[s].is_none_or(|(g, _)| gap < g) {
                best[s] = Some((gap, d));
            }
        }
        out.extend(best.into_iter().flatten().map(|(_, d)| d));
    }
}

#[cfg(test)]
#[path = "map_tests.rs"]
mod tests;
