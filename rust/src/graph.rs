//! The branch graph of a skeleton: one row per branch, the same set of branches as
//! `skan.summarize(skan.Skeleton(skeleton))` of skan 0.13, plus widths, directions and stability.
//!
//! The rules, as skan applies them (`docs/graph.md`):
//! - every foreground pixel is a node, 8-connected to its foreground neighbours, with edge
//!   length 1 (orthogonal) or √2 (diagonal); node ids are raster order;
//! - junction clusters: among the edges whose both ends have at least three neighbours, only a
//!   minimum spanning tree is kept. Kruskal takes the edges by length, ties in the order of
//!   (smaller id, larger id), which is what scipy's `minimum_spanning_tree` does with its stable
//!   sort of a row-major sparse matrix;
//! - a branch is a walk from a node of degree 1 or at least 3 (in id order, then its neighbours in
//!   id order) through nodes of degree 2 until one of another degree; what is left are cycles of
//!   degree-2 nodes, each walked from its smallest id towards its smaller neighbour;
//! - isolated pixels (degree 0) give no branch, but they count as skeletons in `skeleton_id`,
//!   the rank of a connected component's smallest node id.
//!
//! One pass over the image, 64 bytes at a time without a branch, finds the pixels and a bitmap
//! row of each image row; a window of three such rows gives each pixel of the middle one its
//! neighbourhood, a byte of direction bits, plus the ids of its first neighbours above and
//! below (the others follow from the bits). Nothing image-sized is written, and the graph needs
//! no adjacency lists: spanning trees clear bits, and walks step by direction, with each step's
//! length known from its direction.

use ndarray::ArrayView2;

use crate::error::{Error, Result};
use crate::image::BinaryImage;

/// Branch types, as skan numbers them.
pub const ENDPOINT_ENDPOINT: u8 = 0;
pub const JUNCTION_ENDPOINT: u8 = 1;
pub const JUNCTION_JUNCTION: u8 = 2;
pub const CYCLE: u8 = 3;

/// Widths along each branch: `2·d − 1` px at each pixel, `d` the exact Euclidean distance to the
/// nearest background pixel of the mask.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Widths {
    pub mean: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// The branches of a skeleton, column by column (every vector has one entry per branch).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BranchTable {
    pub skeleton_id: Vec<u32>,
    pub node_id_src: Vec<u32>,
    pub node_id_dst: Vec<u32>,
    pub branch_distance: Vec<f64>,
    pub branch_type: Vec<u8>,
    pub euclidean_distance: Vec<f64>,
    pub src_row: Vec<u32>,
    pub src_col: Vec<u32>,
    pub dst_row: Vec<u32>,
    pub dst_col: Vec<u32>,
    /// Direction of the chord src → dst in degrees in [0, 180): 0 along a row, 90 along a
    /// column; NaN for a cycle.
    pub angle: Vec<f64>,
    pub widths: Option<Widths>,
    /// Share of a branch's pixels that are set in the `stable` image.
    pub stable_fraction: Option<Vec<f64>>,
    /// Branch `i` runs over the raster indices `path_pixels[path_offsets[i]..path_offsets[i+1]]`
    /// from src to dst; a cycle ends where it starts.
    pub path_offsets: Vec<u64>,
    pub path_pixels: Vec<u32>,
}

impl BranchTable {
    /// The number of branches.
    pub fn len(&self) -> usize {
        self.skeleton_id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.skeleton_id.is_empty()
    }

    /// The raster indices of branch `i`, src first.
    pub fn path(&self, i: usize) -> &[u32] {
        &self.path_pixels[self.path_offsets[i] as usize..self.path_offsets[i + 1] as usize]
    }
}

/// Where the widths of [`branch_graph`] come from.
#[derive(Clone, Copy, Debug)]
pub enum WidthSource<'a> {
    /// The mask the skeleton came from: its exact distance transform at the skeleton's pixels.
    Mask(ArrayView2<'a, u8>),
    /// The squared distances to the mask's background, one per skeleton pixel in raster order,
    /// as the filter's medial clearance computes them ([`crate::FilterOutput::skeleton_squared`]).
    Squared(&'a [u32]),
}

/// The branch graph of `skeleton` (any non-zero byte is a skeleton pixel). With `widths`, each
/// branch's widths; with `stable`, the share of each branch's pixels set there. Images must
/// have the skeleton's shape, and squared distances one entry per skeleton pixel.
pub fn branch_graph(
    skeleton: ArrayView2<'_, u8>,
    widths: Option<WidthSource<'_>>,
    stable: Option<ArrayView2<'_, u8>>,
) -> Result<BranchTable> {
    let (rows, cols) = skeleton.dim();
    BinaryImage::check_size(rows, cols)?;
    let mask = match widths {
        Some(WidthSource::Mask(mask)) => Some(mask),
        _ => None,
    };
    for (name, other) in [("mask", &mask), ("stable", &stable)] {
        if let Some(view) = other {
            if view.dim() != (rows, cols) {
                return Err(Error::ShapeMismatch {
                    name,
                    expected: (rows, cols),
                    got: view.dim(),
                });
            }
        }
    }
    let skeleton = skeleton.as_standard_layout();
    let (pixels, mut graph) =
        PixelGraph::scan(skeleton.as_slice().expect("standard layout"), rows, cols);
    if let Some(WidthSource::Squared(squared)) = widths {
        if squared.len() != pixels.len() {
            return Err(Error::LengthMismatch {
                name: "squared distances",
                expected: pixels.len(),
                got: squared.len(),
            });
        }
    }
    graph.keep_junction_spanning_trees();
    // The paths hold node ids until the end.
    let mut table = graph.walk_branches(&pixels);
    let width = |d2: u64| 2.0 * (d2 as f64).sqrt() - 1.0;
    match widths {
        Some(WidthSource::Mask(mask)) => {
            let mask = mask.as_standard_layout();
            let mut field =
                DistanceField::new(mask.as_slice().expect("standard layout"), rows, cols);
            // In node order, which is raster order, as the field's column cursors need.
            let widths: Vec<f64> = (0..pixels.len())
                .map(|v| {
                    let (r, c) = pixels.coords(v as u32);
                    width(field.squared(r as usize, c as usize))
                })
                .collect();
            table.widths = Some(branch_widths(&table, &widths));
        }
        Some(WidthSource::Squared(squared)) => {
            let widths: Vec<f64> = squared.iter().map(|&d2| width(u64::from(d2))).collect();
            table.widths = Some(branch_widths(&table, &widths));
        }
        None => {}
    }
    if let Some(stable) = stable {
        let stable = stable.as_standard_layout();
        let stable = stable.as_slice().expect("standard layout");
        table.stable_fraction = Some(per_branch(&table, |nodes| {
            let set = nodes
                .iter()
                .filter(|&&v| stable[pixels.raster(v) as usize] != 0)
                .count();
            set as f64 / nodes.len() as f64
        }));
    }
    for p in &mut table.path_pixels {
        *p = pixels.raster(*p);
    }
    Ok(table)
}

/// The skeleton's pixels in raster order (a pixel's index here is its node id).
struct Pixels {
    /// Each pixel's raster index, `row · cols + col`.
    raster: Vec<u32>,
    cols: usize,
}

impl Pixels {
    /// Pushes the pixels of row `r` at columns `first + k` for the set bits `k` of `set`.
    fn push_set(&mut self, r: usize, first: usize, mut set: u64) {
        let base = (r * self.cols + first) as u32;
        while set != 0 {
            self.raster.push(base + set.trailing_zeros());
            set &= set - 1;
        }
    }

    /// Pushes the pixels of `line`, image row `r`, and writes its bitmap row: bit `c % 64` of
    /// `bits[c / 64]` set for a skeleton pixel at column `c`. `bits` has a word more than the
    /// columns need, so the column right of the last reads 0.
    fn push_row(&mut self, r: usize, line: &[u8], bits: &mut [u64]) {
        let chunks = line.chunks_exact(64);
        let rest = line.len() - chunks.remainder().len();
        for (k, chunk) in chunks.enumerate() {
            let set = nonzero_bytes(chunk.try_into().expect("64 bytes"));
            bits[k] = set;
            if set != 0 {
                self.push_set(r, k * 64, set);
            }
        }
        let tail = line[rest..]
            .iter()
            .enumerate()
            .fold(0u64, |set, (k, &v)| set | u64::from(v != 0) << k);
        bits[rest / 64] = tail;
        self.push_set(r, rest, tail);
    }

    fn len(&self) -> usize {
        self.raster.len()
    }

    fn raster(&self, node: u32) -> u32 {
        self.raster[node as usize]
    }

    /// The row and column of `node`.
    fn coords(&self, node: u32) -> (u32, u32) {
        let raster = self.raster(node);
        (raster / self.cols as u32, raster % self.cols as u32)
    }
}

/// Bits 0, 1, 2 for columns `c - 1`, `c`, `c + 1` of a bitmap row of [`Pixels::push_row`] (0
/// outside the image).
fn three(row: &[u64], c: usize) -> u8 {
    if c == 0 {
        return (row[0] << 1) as u8 & 7;
    }
    let (w, s) = ((c - 1) / 64, (c - 1) % 64);
    let mut v = row[w] >> s;
    if s > 61 {
        v |= row[w + 1] << (64 - s);
    }
    v as u8 & 7
}

/// Bit `k` set for each non-zero byte `k` of `chunk`: the OR of its four 16-byte lanes tells
/// an empty chunk (most of a sparse skeleton) with one compare; otherwise four SSE2 compares
/// and byte-mask moves (SSE2 is part of the x86-64 baseline).
#[cfg(target_arch = "x86_64")]
fn nonzero_bytes(chunk: &[u8; 64]) -> u64 {
    use std::arch::x86_64::{
        __m128i, _mm_cmpeq_epi8, _mm_loadu_si128, _mm_movemask_epi8, _mm_or_si128,
        _mm_setzero_si128,
    };
    // SAFETY: SSE2 is enabled on every x86-64 target, and the unaligned loads read bytes
    // 16k..16k + 16 of the 64-byte `chunk` for k < 4.
    unsafe {
        let lanes: [__m128i; 4] =
            std::array::from_fn(|k| _mm_loadu_si128(chunk.as_ptr().add(16 * k).cast::<__m128i>()));
        let zero = _mm_setzero_si128();
        let any = _mm_or_si128(
            _mm_or_si128(lanes[0], lanes[1]),
            _mm_or_si128(lanes[2], lanes[3]),
        );
        if _mm_movemask_epi8(_mm_cmpeq_epi8(any, zero)) == 0xffff {
            return 0;
        }
        let mut zeros = 0u64;
        for (k, &lane) in lanes.iter().enumerate() {
            let mask = _mm_movemask_epi8(_mm_cmpeq_epi8(lane, zero));
            zeros |= u64::from(mask as u16) << (16 * k);
        }
        !zeros
    }
}

/// [`nonzero_bytes`] in plain integer arithmetic, eight bytes at a time.
#[cfg(any(test, not(target_arch = "x86_64")))]
fn nonzero_bytes_portable(chunk: &[u8; 64]) -> u64 {
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    let mut set = 0u64;
    for (w, bytes) in chunk.chunks_exact(8).enumerate() {
        let word = u64::from_le_bytes(bytes.try_into().expect("8 bytes"));
        // The high bit of each non-zero byte, moved to the byte's lowest bit, then gathered
        // into the top byte: the product puts bit 8k at bit 56 + k, without carries.
        let low = ((((word & LOW7) + LOW7) | word) & !LOW7) >> 7;
        set |= (low.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * w);
    }
    set
}

#[cfg(not(target_arch = "x86_64"))]
use nonzero_bytes_portable as nonzero_bytes;

/// A pixel's 8-neighbourhood, one bit per direction, in the order of the neighbours' ids:
/// 0, 1, 2 the row above (columns `c - 1`, `c`, `c + 1`), 3 left, 4 right, 5, 6, 7 the row below.
/// Direction `d` seen from the neighbour is `7 - d`.
#[derive(Clone, Copy, Default)]
struct Node {
    /// The id of the first skeleton pixel among the three above (the others there follow it).
    up: u32,
    /// The same below.
    down: u32,
    /// The directions that hold a skeleton pixel.
    full: u8,
    /// Those still linked after the junction clusters' spanning trees are kept.
    live: u8,
}

/// Set bits of a byte (a table: the baseline x86-64 target has no population-count instruction).
static ONES: [u8; 256] = {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = (i as u8).count_ones() as u8;
        i += 1;
    }
    t
};

/// `RANK[full][d]`: the set directions of `full` in `d`'s row of three before `d` (0 for left
/// and right), which is how far `d`'s neighbour's id is past [`Node::up`] or [`Node::down`].
static RANK: [[u8; 8]; 256] = {
    let mut t = [[0u8; 8]; 256];
    let mut full = 0;
    while full < 256 {
        let mut d = 0;
        while d < 8 {
            let group = match d {
                0..=2 => full & 0b111 & ((1 << d) - 1),
                5..=7 => (full >> 5) & ((1 << (d - 5)) - 1),
                _ => 0,
            };
            t[full][d] = ONES[group];
            d += 1;
        }
        full += 1;
    }
    t
};

/// The length of a step in each direction.
const STEP: [f64; 8] = {
    let r = std::f64::consts::SQRT_2;
    [r, 1.0, r, 1.0, 1.0, r, 1.0, r]
};

/// The set bits of `bits`, lowest first.
fn directions(mut bits: u8) -> impl Iterator<Item = u32> {
    std::iter::from_fn(move || {
        (bits != 0).then(|| {
            let d = bits.trailing_zeros();
            bits &= bits - 1;
            d
        })
    })
}

/// The 8-connected pixel graph: each node's neighbourhood as bits, from which its neighbours'
/// ids follow without a search.
struct PixelGraph {
    nodes: Vec<Node>,
}

impl PixelGraph {
    /// One pass over `data` (`rows` × `cols` bytes, row-major): its pixels and their graph.
    /// Row `r`'s nodes are built as soon as row `r + 1` is read, from a window of the bitmap
    /// rows and the ids by column of rows `r - 1`, `r` and `r + 1`, so the image is read once
    /// and nothing image-sized is written.
    fn scan(data: &[u8], rows: usize, cols: usize) -> (Pixels, Self) {
        // Room for a sparse skeleton's pixels, which are a few per 64 image pixels.
        let guess = rows * cols / 64;
        let mut pixels = Pixels {
            raster: Vec::with_capacity(guess),
            cols,
        };
        let mut graph = PixelGraph {
            nodes: Vec::with_capacity(guess),
        };
        let words = cols / 64 + 1;
        let width = words * 64;
        // Row `r` of the window is slot `r % 3`. Ids are set where the row has pixels; the
        // other entries are stale and only read for an empty row of three, whose id is not used.
        let mut bits = vec![0u64; 3 * words];
        let mut ids = vec![0u32; 3 * width];
        // The first node of rows r - 1 and r.
        let mut starts = [0usize; 2];
        for (r, line) in data.chunks_exact(cols).enumerate() {
            let slot = r % 3;
            let first = pixels.len();
            pixels.push_row(r, line, &mut bits[slot * words..(slot + 1) * words]);
            let row_ids = &mut ids[slot * width..(slot + 1) * width];
            for i in first..pixels.len() {
                row_ids[pixels.raster[i] as usize - r * cols] = i as u32;
            }
            starts = [starts[1], first];
            if r > 0 {
                let window = Window::new(&bits, &ids, r - 1, rows);
                graph.push_row(&window, &pixels.raster[starts[0]..first], (r - 1) * cols);
            }
        }
        let window = Window::new(&bits, &ids, rows - 1, rows);
        graph.push_row(&window, &pixels.raster[starts[1]..], (rows - 1) * cols);
        (pixels, graph)
    }

    /// Pushes the nodes of the window's middle row, at raster indices `raster`, `row_base` the
    /// index of the row's first column.
    fn push_row(&mut self, window: &Window<'_>, raster: &[u32], row_base: usize) {
        // The first set pixel of a row of three, as a column offset from c - 1.
        const FIRST: [usize; 8] = [0, 0, 1, 0, 2, 0, 1, 0];
        let first_id = |ids: &[u32], bits: u8, c: usize| ids[(c + FIRST[bits as usize]).max(1) - 1];
        for &i in raster {
            let c = i as usize - row_base;
            let mut node = Node::default();
            if let Some((bits, ids)) = window.above {
                let up = three(bits, c);
                node.up = first_id(ids, up, c);
                node.full = up;
            }
            let side = three(window.here, c);
            node.full |= (side & 1) << 3 | (side & 4) << 2;
            if let Some((bits, ids)) = window.below {
                let down = three(bits, c);
                node.down = first_id(ids, down, c);
                node.full |= down << 5;
            }
            node.live = node.full;
            self.nodes.push(node);
        }
    }

    fn len(&self) -> usize {
        self.nodes.len()
    }

    /// The number of live neighbours.
    fn degree(&self, v: u32) -> u8 {
        ONES[self.nodes[v as usize].live as usize]
    }

    /// The id of `v`'s neighbour in direction `d` (which `v` must have).
    fn neighbor(&self, v: u32, d: u32) -> u32 {
        let node = self.nodes[v as usize];
        let base = [
            node.up,
            node.up,
            node.up,
            v.wrapping_sub(1),
            v.wrapping_add(1),
            node.down,
            node.down,
            node.down,
        ][d as usize];
        base + u32::from(RANK[node.full as usize][d as usize])
    }

    /// skan's `_mst_junctions`: drops the edges between junction pixels (degree ≥ 3) that are
    /// not in the minimum spanning forest of those edges.
    fn keep_junction_spanning_trees(&mut self) {
        let mut straight = Vec::new();
        let mut diagonal = Vec::new();
        for a in 0..self.len() as u32 {
            if self.degree(a) < 3 {
                continue;
            }
            // Directions 4 to 7 lead to larger ids, in id order.
            for d in directions(self.nodes[a as usize].live & 0xf0) {
                let b = self.neighbor(a, d);
                if self.degree(b) >= 3 {
                    if d == 4 || d == 6 {
                        straight.push((a, b, d));
                    } else {
                        diagonal.push((a, b, d));
                    }
                }
            }
        }
        if straight.len() + diagonal.len() < 3 {
            return; // fewer than three edges cannot close a cycle
        }
        let mut forest = DisjointSets::new(self.len());
        let mut dropped = Vec::new();
        for &(a, b, d) in straight.iter().chain(&diagonal) {
            if !forest.union(a, b) {
                dropped.push((a, b, d));
            }
        }
        for (a, b, d) in dropped {
            self.nodes[a as usize].live &= !(1 << d);
            self.nodes[b as usize].live &= !(1 << (7 - d));
        }
    }

    /// skan's `_build_paths`: the branches, walked in skan's order.
    fn walk_branches(&self, pixels: &Pixels) -> BranchTable {
        let n = self.len();
        let mut walker = Walker {
            graph: self,
            pixels,
            visited: vec![false; n],
            lowest: Vec::new(),
            table: BranchTable {
                path_offsets: vec![0],
                path_pixels: Vec::with_capacity(n + n / 8),
                ..BranchTable::default()
            },
        };
        for s in 0..n as u32 {
            let d = self.degree(s);
            if d == 0 || d == 2 {
                continue;
            }
            for dir in directions(self.nodes[s as usize].live) {
                let t = self.neighbor(s, dir);
                // A degree-2 neighbour was walked over iff it is visited; a branch between two
                // nodes of other degrees (one edge long) is walked from its smaller id.
                let walked = if self.degree(t) == 2 {
                    walker.visited[t as usize]
                } else {
                    t < s
                };
                if !walked {
                    walker.walk(s, dir);
                }
            }
        }
        // What is left are cycles of degree-2 pixels, walked towards the smaller neighbour.
        for s in 0..n as u32 {
            if self.degree(s) == 2 && !walker.visited[s as usize] {
                walker.visited[s as usize] = true;
                let live = self.nodes[s as usize].live;
                walker.walk(s, live.trailing_zeros());
            }
        }
        let mut table = walker.table;
        table.skeleton_id = self.skeleton_ids(&table, &walker.lowest);
        table
    }

    /// scipy's `connected_components` labels of the branches' skeletons: components ranked by
    /// their smallest node id, isolated pixels included. Branches sharing an end lie on one
    /// component, and every other pixel lies on exactly one branch, so a union–find over the
    /// branches' ends and their smallest node ids (`lowest`) finds them.
    fn skeleton_ids(&self, table: &BranchTable, lowest: &[u32]) -> Vec<u32> {
        let n = self.len();
        let mut ends = DisjointSets::new(n);
        for (&src, &dst) in table.node_id_src.iter().zip(&table.node_id_dst) {
            ends.union(src, dst);
        }
        let mut component_low = vec![u32::MAX; n];
        let roots: Vec<u32> = table
            .node_id_src
            .iter()
            .zip(lowest)
            .map(|(&src, &low)| {
                let root = find(&mut ends.parent, src);
                let slot = &mut component_low[root as usize];
                *slot = (*slot).min(low);
                root
            })
            .collect();
        // Each component's smallest id, and each isolated pixel's, in order: their ranks.
        let mut keys: Vec<u32> = (0..n as u32)
            .filter(|&v| self.degree(v) == 0 || component_low[v as usize] != u32::MAX)
            .map(|v| component_low[v as usize].min(v))
            .collect();
        keys.sort_unstable();
        roots
            .iter()
            .map(|&root| keys.partition_point(|&k| k < component_low[root as usize]) as u32)
            .collect()
    }
}

/// Rows `r - 1`, `r` and `r + 1` of [`PixelGraph::scan`]'s window, each as its bitmap row and
/// its ids by column (none above the first row or below the last).
struct Window<'a> {
    above: Option<(&'a [u64], &'a [u32])>,
    here: &'a [u64],
    below: Option<(&'a [u64], &'a [u32])>,
}

impl<'a> Window<'a> {
    /// The window around row `r` of `rows`, from the slots `r % 3` of `bits` and `ids`.
    fn new(bits: &'a [u64], ids: &'a [u32], r: usize, rows: usize) -> Self {
        let (words, width) = (bits.len() / 3, ids.len() / 3);
        let row = |r: usize| {
            let slot = r % 3;
            (
                &bits[slot * words..(slot + 1) * words],
                &ids[slot * width..(slot + 1) * width],
            )
        };
        Window {
            above: (r > 0).then(|| row(r - 1)),
            here: row(r).0,
            below: (r + 1 < rows).then(|| row(r + 1)),
        }
    }
}

struct Walker<'a> {
    graph: &'a PixelGraph,
    pixels: &'a Pixels,
    visited: Vec<bool>,
    /// The smallest node id on each branch.
    lowest: Vec<u32>,
    table: BranchTable,
}

impl Walker<'_> {
    /// The branch from `src` that leaves it in direction `dir`.
    fn walk(&mut self, src: u32, dir: u32) {
        let (graph, pixels) = (self.graph, self.pixels);
        let t = &mut self.table;
        t.path_pixels.push(src);
        let (mut dir, mut cur) = (dir, graph.neighbor(src, dir));
        let (mut distance, mut lowest) = (0.0, src);
        loop {
            t.path_pixels.push(cur);
            lowest = lowest.min(cur);
            distance += STEP[dir as usize];
            let live = graph.nodes[cur as usize].live;
            if ONES[live as usize] != 2 || cur == src {
                break;
            }
            self.visited[cur as usize] = true;
            // On, by the other live direction than the way back.
            dir = (live & !(1 << (7 - dir))).trailing_zeros();
            cur = graph.neighbor(cur, dir);
        }
        let dst = cur;
        self.lowest.push(lowest);
        let tip = |v: u32| graph.degree(v) == 1;
        let kind = if src == dst {
            CYCLE
        } else if tip(src) && tip(dst) {
            ENDPOINT_ENDPOINT
        } else if tip(src) || tip(dst) {
            JUNCTION_ENDPOINT
        } else {
            JUNCTION_JUNCTION
        };
        let ((sr, sc), (dr, dc)) = (pixels.coords(src), pixels.coords(dst));
        let rise = f64::from(dr) - f64::from(sr);
        let run = f64::from(dc) - f64::from(sc);
        t.node_id_src.push(src);
        t.node_id_dst.push(dst);
        t.branch_distance.push(distance);
        t.branch_type.push(kind);
        t.euclidean_distance.push((rise * rise + run * run).sqrt());
        t.angle.push(if kind == CYCLE {
            f64::NAN
        } else {
            chord_angle(rise, run)
        });
        t.src_row.push(sr);
        t.src_col.push(sc);
        t.dst_row.push(dr);
        t.dst_col.push(dc);
        t.path_offsets.push(t.path_pixels.len() as u64);
    }
}

/// Degrees in [0, 180) of a chord `rise` rows down and `run` columns right: 0 along a row,
/// 90 along a column, increasing counter-clockwise as the image is shown.
fn chord_angle(rise: f64, run: f64) -> f64 {
    let degrees = (-rise).atan2(run).to_degrees().rem_euclid(180.0);
    // Adding 0.0 turns the -0.0 of a leftward chord into 0.0.
    if degrees >= 180.0 {
        0.0
    } else {
        degrees + 0.0
    }
}

/// Union–find over node ids.
struct DisjointSets {
    parent: Vec<u32>,
}

impl DisjointSets {
    fn new(nodes: usize) -> Self {
        DisjointSets {
            parent: (0..nodes as u32).collect(),
        }
    }

    /// Joins the sets of `a` and `b`; false if they were one set already.
    fn union(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (find(&mut self.parent, a), find(&mut self.parent, b));
        if ra == rb {
            return false;
        }
        self.parent[ra.max(rb) as usize] = ra.min(rb);
        true
    }
}

/// The root of `x`, halving the path on the way.
fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let up = parent[parent[x as usize] as usize];
        parent[x as usize] = up;
        x = up;
    }
    x
}

/// One value per branch from its distinct pixels (a cycle's repeated first pixel counts once).
fn per_branch(table: &BranchTable, mut f: impl FnMut(&[u32]) -> f64) -> Vec<f64> {
    (0..table.len())
        .map(|i| {
            let path = table.path(i);
            let distinct = if table.branch_type[i] == CYCLE || path.first() == path.last() {
                &path[..path.len() - 1]
            } else {
                path
            };
            f(distinct)
        })
        .collect()
}

fn branch_widths(table: &BranchTable, node_widths: &[f64]) -> Widths {
    let mut widths = Widths::default();
    let mut stats = |nodes: &[u32]| {
        let (mut sum, mut lo, mut hi) = (0.0, f64::INFINITY, f64::NEG_INFINITY);
        for &v in nodes {
            let w = node_widths[v as usize];
            sum += w;
            lo = lo.min(w);
            hi = hi.max(w);
        }
        widths.min.push(lo);
        widths.max.push(hi);
        sum / nodes.len() as f64
    };
    let mean = per_branch(table, &mut stats);
    widths.mean = mean;
    widths
}

/// Exact squared Euclidean distances to the nearest background pixel, evaluated on demand.
///
/// One pass over the mask, eight bytes at a time, records where each column switches between
/// background and foreground; the vertical distance at a pixel is then a binary search in its
/// column, and a query searches sideways from its column until the column offset alone exceeds
/// the best distance found. No full-size distance image is made.
struct DistanceField<'a> {
    mask: &'a [u8],
    cols: usize,
    /// Rows of column `c` where the mask switches, counting a background row above the image:
    /// `switches[starts[c]..starts[c + 1]]`, ascending, a foreground run's first row then the
    /// first background row after it, and so on.
    switches: Vec<u32>,
    /// Per column, the foreground run of the row last asked for; queries come in raster
    /// order, so each column's cursor only moves down.
    runs: Vec<Run>,
    /// scipy's `distance_transform_edt` of an image without background measures to the pixel
    /// (−1, 0) just outside it.
    no_background: bool,
}

/// A column's switches `switches[cursor..end]` below its run `[first, stop)` (`stop` is
/// `u32::MAX` for a run to the bottom edge).
#[derive(Clone, Copy)]
struct Run {
    first: u32,
    stop: u32,
    cursor: u32,
    end: u32,
}

/// The vertical distance of a column without background: far enough that no sideways search
/// stops on it, small enough that its square plus any column offset's fits in a u64.
const FAR: u64 = 1 << 30;

impl<'a> DistanceField<'a> {
    fn new(mask: &'a [u8], rows: usize, cols: usize) -> Self {
        let mut found: Vec<(u32, u32)> = Vec::new();
        let zeros = vec![0u8; cols];
        let mut above: &[u8] = &zeros;
        for (r, line) in mask.chunks_exact(cols).enumerate() {
            // Rows mostly equal the one above: compare 32 bytes at a time.
            let (blocks, tail) = (line.chunks_exact(32), cols - cols % 32);
            for (b, (block, up)) in blocks.zip(above.chunks_exact(32)).enumerate() {
                if block != up {
                    switches_in(&mut found, r, b * 32, block, up);
                }
            }
            switches_in(&mut found, r, tail, &line[tail..], &above[tail..]);
            above = line;
        }
        // Bucket by column; the scan order keeps each column's rows ascending.
        let mut starts = vec![0u32; cols + 1];
        for &(_, c) in &found {
            starts[c as usize + 1] += 1;
        }
        for c in 0..cols {
            starts[c + 1] += starts[c];
        }
        let mut next = starts.clone();
        let mut switches = vec![0u32; found.len()];
        for (r, c) in found {
            switches[next[c as usize] as usize] = r;
            next[c as usize] += 1;
        }
        debug_assert_eq!(mask.len(), rows * cols);
        let runs = starts
            .windows(2)
            .map(|w| Run {
                first: 0,
                stop: 0,
                cursor: w[0],
                end: w[1],
            })
            .collect();
        DistanceField {
            mask,
            cols,
            switches,
            runs,
            no_background: !mask.contains(&0),
        }
    }

    /// Rows from `(r, c)` to the nearest background pixel in column `c` (`FAR` if none); `r`
    /// must not be above a row asked for before in this column.
    fn column_distance(&mut self, r: usize, c: usize) -> u64 {
        if self.mask[r * self.cols + c] == 0 {
            return 0;
        }
        let run = &mut self.runs[c];
        let row = r as u32;
        if !(run.first <= row && row < run.stop) {
            // (r, c) is foreground: the last switch at or above r starts its run.
            let (mut after, end) = (run.cursor as usize, run.end as usize);
            while after < end && self.switches[after] <= row {
                after += 1;
            }
            run.cursor = after as u32;
            run.first = self.switches[after - 1];
            run.stop = if after < end {
                self.switches[after]
            } else {
                u32::MAX
            };
        }
        let up = if run.first == 0 {
            FAR
        } else {
            u64::from(row - run.first + 1)
        };
        let down = if run.stop == u32::MAX {
            FAR
        } else {
            u64::from(run.stop - row)
        };
        up.min(down)
    }

    /// The squared distance at `(r, c)`; queries must come in raster order.
    fn squared(&mut self, r: usize, c: usize) -> u64 {
        if self.no_background {
            return ((r + 1) * (r + 1) + c * c) as u64;
        }
        let cols = self.cols;
        let mut g = |x: usize| self.column_distance(r, x).pow(2);
        let mut best = g(c);
        let mut k = 1usize;
        while ((k * k) as u64) < best && (k <= c || c + k < cols) {
            let kk = (k * k) as u64;
            if k <= c {
                best = best.min(kk + g(c - k));
            }
            if c + k < cols {
                best = best.min(kk + g(c + k));
            }
            k += 1;
        }
        best
    }
}

/// Appends `(row, column)` for each byte where `line` and `above` differ in being zero.
fn switches_in(found: &mut Vec<(u32, u32)>, r: usize, first: usize, line: &[u8], above: &[u8]) {
    for (k, (&v, &u)) in line.iter().zip(above).enumerate() {
        if (v != 0) != (u != 0) {
            found.push((r as u32, (first + k) as u32));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn art(text: &str) -> Array2<u8> {
        let lines: Vec<&str> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        let mut image = Array2::zeros((lines.len(), lines[0].len()));
        for (r, line) in lines.iter().enumerate() {
            for (c, ch) in line.chars().enumerate() {
                image[(r, c)] = u8::from(ch == '#');
            }
        }
        image
    }

    fn graph(text: &str) -> BranchTable {
        branch_graph(art(text).view(), None, None).unwrap()
    }

    /// A branch as (src, dst, type, distance), the ends as (row, col).
    type Row = ((u32, u32), (u32, u32), u8, f64);

    fn rows(t: &BranchTable) -> Vec<Row> {
        (0..t.len())
            .map(|i| {
                (
                    (t.src_row[i], t.src_col[i]),
                    (t.dst_row[i], t.dst_col[i]),
                    t.branch_type[i],
                    t.branch_distance[i],
                )
            })
            .collect()
    }

    #[test]
    fn a_line_is_one_tip_to_tip_branch() {
        let t = graph(
            "
            .....
            .###.
            ....#",
        );
        assert_eq!(
            rows(&t),
            vec![((1, 1), (2, 4), 0, 2.0 + std::f64::consts::SQRT_2)]
        );
        assert_eq!(t.path(0), &[6, 7, 8, 14]);
        assert_eq!(t.euclidean_distance[0], 10f64.sqrt());
    }

    #[test]
    fn isolated_pixels_give_no_branch_but_a_skeleton_id() {
        let t = graph(
            "
            #....
            ..###",
        );
        assert_eq!(t.len(), 1);
        assert_eq!(t.skeleton_id, vec![1]);
        assert_eq!(t.node_id_src, vec![1]);
        let two = graph(
            "
            ##.##
            ##.##",
        );
        assert_eq!(two.skeleton_id, vec![0, 1]);
    }

    #[test]
    fn a_plus_keeps_its_centre_as_the_one_junction() {
        // The centre and its four arms' first pixels all have degree >= 3: the spanning tree
        // keeps the four straight edges and drops the four diagonal ones.
        let t = graph(
            "
            ...#...
            ...#...
            ...#...
            #######
            ...#...
            ...#...
            ...#...",
        );
        assert_eq!(t.len(), 4);
        assert!(t.branch_type.iter().all(|&k| k == JUNCTION_ENDPOINT));
        assert!(t.branch_distance.iter().all(|&d| d == 3.0));
        let centre = 3 * 7 + 3;
        assert!(
            (0..4).all(|i| t.path(i).first() == Some(&centre) || t.path(i).last() == Some(&centre))
        );
    }

    #[test]
    fn a_two_by_two_block_keeps_a_spanning_tree() {
        // Every pixel of the block has degree 3. Of its straight edges (0,1), (0,2), (1,3)
        // stay and (2,3) closes a cycle; both diagonals go. Pixels 0 and 1 are left with
        // degree 2, so the block is one tip-to-tip branch 2-0-1-3, as skan finds.
        let t = graph(
            "
            ##
            ##",
        );
        assert_eq!(rows(&t), vec![((1, 0), (1, 1), ENDPOINT_ENDPOINT, 3.0)]);
        assert_eq!(t.path(0), &[2, 0, 1, 3]);
    }

    #[test]
    fn a_ring_is_one_cycle_from_its_first_pixel() {
        let t = graph(
            "
            .#.
            #.#
            .#.",
        );
        assert_eq!(
            rows(&t),
            vec![((0, 1), (0, 1), CYCLE, 4.0 * std::f64::consts::SQRT_2)]
        );
        assert_eq!(t.path(0), &[1, 3, 7, 5, 1]);
        assert!(t.angle[0].is_nan());
    }

    #[test]
    fn a_ring_on_a_stem_is_a_cycle_at_the_junction() {
        let t = graph(
            "
            .#.
            #.#
            .#.
            .#.
            .#.",
        );
        let mut kinds = t.branch_type.clone();
        kinds.sort();
        assert_eq!(kinds, vec![JUNCTION_ENDPOINT, CYCLE]);
    }

    #[test]
    fn chord_angles_follow_the_image() {
        assert_eq!(chord_angle(0.0, 5.0), 0.0);
        assert!(chord_angle(0.0, -5.0).is_sign_positive() && chord_angle(0.0, -5.0) == 0.0);
        assert_eq!(chord_angle(-3.0, 0.0), 90.0);
        assert_eq!(chord_angle(3.0, 0.0), 90.0);
        assert_eq!(chord_angle(-1.0, 1.0), 45.0);
        assert_eq!(chord_angle(1.0, 1.0), 135.0);
    }

    #[test]
    fn widths_come_from_the_exact_distance_transform() {
        let skeleton = art("
            .......
            .......
            .#####.
            .......
            .......");
        let mut mask = Array2::zeros((5, 7));
        mask.slice_mut(ndarray::s![1..4, 0..7]).fill(1u8);
        let t = branch_graph(
            skeleton.view(),
            Some(WidthSource::Mask(mask.view())),
            Some(skeleton.view()),
        )
        .unwrap();
        let w = t.widths.unwrap();
        // d = 2 at every pixel of the middle row (background rows 0 and 4): width 3.
        assert_eq!((w.mean[0], w.min[0], w.max[0]), (3.0, 3.0, 3.0));
        assert_eq!(t.stable_fraction.unwrap(), vec![1.0]);
    }

    #[test]
    fn squared_distances_give_the_widths_of_the_mask() {
        let skeleton = art("
            .......
            ..#....
            .#.###.
            ...#...
            .......");
        let mut mask = Array2::zeros((5, 7));
        mask.slice_mut(ndarray::s![1..4, 0..6]).fill(1u8);
        let from_mask =
            branch_graph(skeleton.view(), Some(WidthSource::Mask(mask.view())), None).unwrap();
        let (rows, cols) = mask.dim();
        let mut field = DistanceField::new(mask.as_slice().unwrap(), rows, cols);
        let squared: Vec<u32> = skeleton
            .indexed_iter()
            .filter(|&(_, &v)| v != 0)
            .map(|((r, c), _)| field.squared(r, c) as u32)
            .collect();
        let from_squared =
            branch_graph(skeleton.view(), Some(WidthSource::Squared(&squared)), None).unwrap();
        assert!(from_mask.widths.is_some());
        assert_eq!(from_squared, from_mask);
        assert!(matches!(
            branch_graph(
                skeleton.view(),
                Some(WidthSource::Squared(&squared[1..])),
                None
            ),
            Err(Error::LengthMismatch {
                expected: 6,
                got: 5,
                ..
            })
        ));
    }

    #[test]
    fn distance_field_matches_brute_force() {
        let mut seed = 7u64;
        for trial in 0..40 {
            let (rows, cols) = (1 + trial % 9, 1 + (trial * 7) % 71);
            let mask: Vec<u8> = (0..rows * cols)
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    u8::from((seed >> 33) % 5 != 0)
                })
                .collect();
            let mut field = DistanceField::new(&mask, rows, cols);
            for r in 0..rows {
                for c in 0..cols {
                    let mut best = u64::MAX;
                    for (i, &m) in mask.iter().enumerate() {
                        if m == 0 {
                            let (dr, dc) =
                                ((i / cols) as i64 - r as i64, (i % cols) as i64 - c as i64);
                            best = best.min((dr * dr + dc * dc) as u64);
                        }
                    }
                    if best == u64::MAX {
                        best = ((r + 1) * (r + 1) + c * c) as u64;
                    }
                    assert_eq!(field.squared(r, c), best, "{rows}x{cols} at ({r}, {c})");
                }
            }
        }
    }

    #[test]
    fn long_vertical_distances_are_exact() {
        // A column of 600 foreground rows between background rows.
        let (rows, cols) = (602, 3);
        let mut mask = vec![1u8; rows * cols];
        mask[..cols].fill(0);
        mask[(rows - 1) * cols..].fill(0);
        let squared =
            |mask: &[u8], r: usize, c: usize| DistanceField::new(mask, rows, cols).squared(r, c);
        assert_eq!(squared(&mask, 300, 1), 300 * 300);
        assert_eq!(squared(&mask, 1, 0), 1);
        // A column without background: the search goes sideways to the others.
        mask[..cols].fill(1);
        mask[(rows - 1) * cols] = 1;
        assert_eq!(squared(&mask, rows - 1, 0), 1);
        assert_eq!(squared(&mask, 0, 0), 1 + (rows as u64 - 1).pow(2));
    }

    #[test]
    fn shapes_must_agree_and_empty_skeletons_have_no_branches() {
        let skeleton = Array2::<u8>::zeros((3, 4));
        let mask = Array2::<u8>::zeros((4, 3));
        assert!(matches!(
            branch_graph(skeleton.view(), Some(WidthSource::Mask(mask.view())), None),
            Err(Error::ShapeMismatch { .. })
        ));
        let t = branch_graph(skeleton.view(), None, None).unwrap();
        assert!(t.is_empty());
        assert_eq!(t.path_offsets, vec![0]);
    }

    #[test]
    fn nonzero_bytes_are_found_in_any_pattern() {
        let mut seed = 11u64;
        for trial in 0..200 {
            let mut chunk = [0u8; 64];
            for byte in chunk.iter_mut() {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                // Sparse and dense chunks, and every byte value, 0x80 and 0x01 included.
                if (seed >> 40) % 8 < trial % 9 {
                    *byte = (seed >> 24) as u8 | 1 << ((seed >> 33) % 8);
                }
            }
            let expected = chunk
                .iter()
                .enumerate()
                .fold(0u64, |set, (k, &v)| set | u64::from(v != 0) << k);
            assert_eq!(nonzero_bytes(&chunk), expected);
            assert_eq!(nonzero_bytes_portable(&chunk), expected);
        }
    }

    #[test]
    fn pixels_are_found_in_every_block_of_a_row() {
        let (rows, cols) = (3, 101);
        let mut data = vec![0u8; rows * cols];
        let set = [
            (0, 0),
            (0, 31),
            (0, 32),
            (1, 39),
            (1, 64),
            (2, 95),
            (2, 96),
            (2, 100),
        ];
        for &(r, c) in &set {
            data[r * cols + c] = 7;
        }
        let (pixels, graph) = PixelGraph::scan(&data, rows, cols);
        let found: Vec<(u32, u32)> = (0..pixels.len() as u32).map(|v| pixels.coords(v)).collect();
        let expected: Vec<(u32, u32)> = set.iter().map(|&(r, c)| (r as u32, c as u32)).collect();
        assert_eq!(found, expected);
        assert_eq!(graph.len(), set.len());
    }

    #[test]
    fn the_window_gives_every_pixel_its_neighbours() {
        // Every direction, seen from the pixel: (row, column) offsets.
        const OFFSET: [(isize, isize); 8] = [
            (-1, -1),
            (-1, 0),
            (-1, 1),
            (0, -1),
            (0, 1),
            (1, -1),
            (1, 0),
            (1, 1),
        ];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for (rows, cols) in [
            (1, 1),
            (1, 70),
            (5, 1),
            (4, 63),
            (7, 64),
            (6, 129),
            (9, 200),
        ] {
            for density in [2u64, 5, 9] {
                let data: Vec<u8> = (0..rows * cols)
                    .map(|_| {
                        state ^= state << 13;
                        state ^= state >> 7;
                        state ^= state << 17;
                        u8::from(state % 10 < density)
                    })
                    .collect();
                let (pixels, graph) = PixelGraph::scan(&data, rows, cols);
                let mut id = vec![u32::MAX; rows * cols];
                for v in 0..pixels.len() as u32 {
                    id[pixels.raster(v) as usize] = v;
                }
                assert_eq!(pixels.len(), data.iter().filter(|&&b| b != 0).count());
                for v in 0..pixels.len() as u32 {
                    let (r, c) = pixels.coords(v);
                    for (d, &(dr, dc)) in OFFSET.iter().enumerate() {
                        let (nr, nc) = (r as isize + dr, c as isize + dc);
                        let inside =
                            (0..rows as isize).contains(&nr) && (0..cols as isize).contains(&nc);
                        let other = if inside {
                            id[nr as usize * cols + nc as usize]
                        } else {
                            u32::MAX
                        };
                        let full = graph.nodes[v as usize].full & (1 << d) != 0;
                        assert_eq!(
                            full,
                            other != u32::MAX,
                            "{rows}x{cols} pixel {v} direction {d}"
                        );
                        if full {
                            assert_eq!(graph.neighbor(v, d as u32), other);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn any_memory_layout_gives_the_same_graph() {
        let image = art("
            #...#
            .#.#.
            ..#..
            ..#..");
        let transposed = image.t().to_owned();
        let fortran = transposed.t();
        assert_eq!(
            branch_graph(image.view(), None, None).unwrap(),
            branch_graph(fortran, None, None).unwrap()
        );
    }
}
