//! Tiled log-odds occupancy grid, tiles shared copy-on-write between particles.
//!
//! Cells hold `f32` log-odds. (Fixed-point `i16` cells halve the bytes, but their
//! exact sums break the ties that `f32` rounding breaks, e.g. 2 hits and 3 misses
//! landing exactly on the 0.5 threshold, and that changed the raw-odometry results on
//! ACES; kept as `f32`, the maps equal the earlier ones bit for bit.)
//!
//! The grid is a growable rectangle of chunks, each 16 × 16 tile slots; a slot holds
//! an `Arc<Tile>` (or nothing, for never-touched space), and a chunk is itself an
//! `Arc` (or nothing). Cloning a grid clones the chunk vector, one pointer per 12.8 m
//! square; the first write to a tile that another grid still shares clones its chunk
//! (256 pointers) and that tile (`Arc::make_mut`, twice). This is GMapping's patch map
//! with reference counting, minus its manual bookkeeping, and one level up: with one
//! pointer per tile, a resampling on fr-clinic's 400 × 250 m copied and dropped
//! 156,000 slots per particle, 30% of the filter's time.
//!
//! A write that leaves a cell as it is, a cell already held at the clamp, is not a
//! write: the map update reads a shared tile first and un-shares it only for a cell
//! that changes. Space seen again and again (free space crossed by every scan, walls
//! hit by every scan) then stays shared between the particles: on the simulated
//! teams they hold 30-50% fewer tiles (docs/benchmarks.md).
//!
//! Nor is a beam's walk across a tile whose every cell sits at the free clamp (the
//! floor): such a tile is marked in its chunk, and the walk jumps to where the beam
//! leaves it (`Line::leave_box`) without reading it. On a simulated team that is
//! half the cells the beams cross.

use crate::geometry::floor_i32;
use std::collections::HashSet;
use std::ops::Range;
use std::sync::Arc;

/// Cells per tile side (a power of two, so cell -> tile is a shift): 16 cells of
/// 0.05 m, 0.8 m. Small tiles keep what a particle copies on its first write after a
/// resampling small; larger ones make copying a whole grid (one pointer a tile)
/// cheaper.
pub const TILE_BITS: u32 = 4;
pub const TILE_SIZE: usize = 1 << TILE_BITS;
const TILE_MASK: i32 = (TILE_SIZE as i32) - 1;
/// Tiles per chunk side (a power of two): 16 tiles of 0.8 m, 12.8 m.
const CHUNK_BITS: u32 = 4;
const CHUNK_SIZE: usize = 1 << CHUNK_BITS;
const CHUNK_MASK: i32 = (CHUNK_SIZE as i32) - 1;
/// Cell coordinate to chunk coordinate: a shift.
const CELL_TO_CHUNK: u32 = TILE_BITS + CHUNK_BITS;
/// Cells per chunk side: 256 cells of 0.05 m, 12.8 m.
pub const CHUNK_CELLS: i32 = 1 << CELL_TO_CHUNK;
/// Chunks added beyond the requested area when the grid grows, so growth is rare.
const GROW_MARGIN_CHUNKS: i32 = 1;

/// A square of tile slots, shared between grids like the tiles.
#[derive(Clone, Debug)]
struct Chunk {
    tiles: [Option<Arc<Tile>>; CHUNK_SIZE * CHUNK_SIZE],
    /// A bit per slot: its tile is all at `floor` (`Tile::all_at_floor`). Set after a
    /// beam writes a tile that it leaves so (`mark_if_at_floor`), cleared by any
    /// write access (`tile_mut`): a set bit is always true. A beam reads it here, on
    /// the chunk's line that every tile of the chunk shares, not on the tile's own.
    at_floor: [u64; CHUNK_SIZE * CHUNK_SIZE / 64],
    floor: f32,
}

impl Chunk {
    fn empty() -> Self {
        Chunk { tiles: std::array::from_fn(|_| None), at_floor: [0; CHUNK_SIZE * CHUNK_SIZE / 64], floor: f32::NAN }
    }

    /// Tile (tx, ty) of this chunk to write, created if need be and un-shared.
    #[inline]
    fn tile_mut(&mut self, tx: i32, ty: i32) -> &mut Tile {
        let i = tile_in_chunk(tx, ty);
        self.at_floor[i / 64] &= !(1 << (i % 64));
        Arc::make_mut(self.tiles[i].get_or_insert_with(|| Arc::new(Tile::empty())))
    }

    /// Whether tile (tx, ty) is marked all at -`clamp`.
    #[inline]
    fn tile_at_floor(&self, tx: i32, ty: i32, clamp: f32) -> bool {
        let i = tile_in_chunk(tx, ty);
        self.floor == -clamp && self.at_floor[i / 64] >> (i % 64) & 1 == 1
    }

    /// Marks tile (tx, ty) if it is all at -`clamp`.
    #[inline]
    fn mark_if_at_floor(&mut self, tx: i32, ty: i32, clamp: f32) {
        let i = tile_in_chunk(tx, ty);
        if self.tiles[i].as_deref().is_some_and(|t| t.all_at_floor(clamp)) {
            if self.floor != -clamp {
                self.at_floor = [0; CHUNK_SIZE * CHUNK_SIZE / 64];
                self.floor = -clamp;
            }
            self.at_floor[i / 64] |= 1 << (i % 64);
        }
    }
}

/// The slot of tile (tx, ty) inside its chunk.
#[inline]
fn tile_in_chunk(tx: i32, ty: i32) -> usize {
    (((ty & CHUNK_MASK) as usize) << CHUNK_BITS) + (tx & CHUNK_MASK) as usize
}

/// A square of log-odds cells; 0.0 means never observed. Two bit masks,
/// one row a `u16`, say which cells are observed and which are occupied (above the
/// grid's threshold), so that the sensor model reads one cache line per tile.
#[derive(Clone, Debug)]
#[repr(C, align(64))]
pub struct Tile {
    known: [u16; TILE_SIZE],
    occupied: [u16; TILE_SIZE],
    pub cells: [f32; TILE_SIZE * TILE_SIZE],
    /// How many cells sit at `floor`: -clamp, the free end of the clamp the last write
    /// used (NaN before the first). A tile whose every cell is there is open space
    /// seen again and again, which a free beam crosses without changing a cell
    /// (`GridBand::add_beam` jumps across it).
    at_floor: u16,
    floor: f32,
}

/// Cells in a tile: `Tile::at_floor` when every one is at the floor.
const TILE_CELLS: u16 = (TILE_SIZE * TILE_SIZE) as u16;

const _: () = assert!(TILE_SIZE <= 16, "a tile row's bit mask is a u16");

impl Tile {
    fn empty() -> Self {
        Tile {
            known: [0; TILE_SIZE],
            occupied: [0; TILE_SIZE],
            cells: [0.0; TILE_SIZE * TILE_SIZE],
            at_floor: 0,
            floor: f32::NAN,
        }
    }

    /// Whether every cell is at -`clamp`: adding a free log-odds to any leaves it.
    #[inline]
    fn all_at_floor(&self, clamp: f32) -> bool {
        self.at_floor == TILE_CELLS && self.floor == -clamp
    }

    /// Sets cell (col, row) to `v`, written with clamp `clamp`, and its bits and count.
    #[inline]
    fn set(&mut self, col: usize, row: usize, v: f32, occupied_above: f32, clamp: f32) {
        if self.floor != -clamp {
            // A write with another clamp than the last (or the first write): count anew.
            self.floor = -clamp;
            self.at_floor = self.cells.iter().filter(|&&c| c == -clamp).count() as u16;
        }
        let i = (row << TILE_BITS) + col;
        self.at_floor -= u16::from(self.cells[i] == self.floor);
        self.at_floor += u16::from(v == self.floor);
        self.cells[i] = v;
        let bit = 1u16 << col;
        self.known[row] |= bit;
        if v > occupied_above {
            self.occupied[row] |= bit;
        } else {
            self.occupied[row] &= !bit;
        }
    }
}

/// What the sensor model needs of a cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellState {
    Unknown,
    Free,
    Occupied,
}

/// A cell's value plus `delta`, clamped to [-clamp, clamp]. An observed cell that
/// sums back to zero is nudged off it, so that 0.0 keeps meaning "never observed".
#[inline]
fn added(cell: f32, delta: f32, clamp: f32) -> f32 {
    let v = (cell + delta).clamp(-clamp, clamp);
    if v == 0.0 {
        f32::EPSILON.copysign(delta)
    } else {
        v
    }
}

/// An integer cell coordinate: `floor(world / resolution)`.
pub type Cell = (i32, i32);

#[derive(Clone, Debug)]
pub struct TiledGrid {
    resolution_m: f64,
    /// Cells above this log-odds are `Occupied` (`state`).
    occupied_above: f32,
    /// Chunk coordinate of chunk slot (0, 0).
    chunk_x0: i32,
    chunk_y0: i32,
    chunks_w: i32,
    chunks_h: i32,
    chunks: Vec<Option<Arc<Chunk>>>,
}

/// Memory figures over a set of grids, counting each shared tile once.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GridMemory {
    /// Tile references held by all grids together (what full copies would store).
    pub tile_refs: usize,
    /// Distinct tiles alive.
    pub unique_tiles: usize,
    /// Distinct tiles referenced by more than one grid.
    pub shared_tiles: usize,
    /// Bytes of the distinct tiles.
    pub tile_bytes: usize,
    /// Bytes of the slot vectors (pointers): each grid's chunk vector, and each
    /// distinct chunk's tile slots.
    pub slot_bytes: usize,
}

impl TiledGrid {
    /// An empty grid whose cells count as occupied above the default threshold.
    pub fn new(resolution_m: f64) -> Self {
        Self::with_threshold(resolution_m, crate::config::GridConfig::default().occupied_threshold_log_odds)
    }

    /// An empty grid whose cells count as occupied above `occupied_above` log-odds.
    pub fn with_threshold(resolution_m: f64, occupied_above: f32) -> Self {
        TiledGrid { resolution_m, occupied_above, chunk_x0: 0, chunk_y0: 0, chunks_w: 0, chunks_h: 0, chunks: Vec::new() }
    }

    /// The log-odds above which `state` says `Occupied`.
    pub fn occupied_above(&self) -> f32 {
        self.occupied_above
    }

    /// Whether a cell is unknown (never observed), free or occupied; the same as
    /// comparing `get` with the threshold, from the tile's bit masks.
    #[inline]
    pub fn state(&self, cell: Cell) -> CellState {
        match self.tile_of(cell) {
            Some(tile) => {
                let (col, row) = ((cell.0 & TILE_MASK) as usize, (cell.1 & TILE_MASK) as usize);
                if tile.known[row] >> col & 1 == 0 {
                    CellState::Unknown
                } else if tile.occupied[row] >> col & 1 == 1 {
                    CellState::Occupied
                } else {
                    CellState::Free
                }
            }
            None => CellState::Unknown,
        }
    }

    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }

    #[inline]
    pub fn cell_of(&self, x_m: f64, y_m: f64) -> Cell {
        (floor_i32(x_m / self.resolution_m), floor_i32(y_m / self.resolution_m))
    }

    /// World coordinates of a cell's centre.
    #[inline]
    pub fn cell_center(&self, cell: Cell) -> (f64, f64) {
        ((cell.0 as f64 + 0.5) * self.resolution_m, (cell.1 as f64 + 0.5) * self.resolution_m)
    }

    /// Index of the chunk holding tile (tx, ty), if the rectangle has it.
    #[inline]
    fn chunk_index(&self, tx: i32, ty: i32) -> Option<usize> {
        let sx = (tx >> CHUNK_BITS) - self.chunk_x0;
        let sy = (ty >> CHUNK_BITS) - self.chunk_y0;
        if sx < 0 || sy < 0 || sx >= self.chunks_w || sy >= self.chunks_h {
            return None;
        }
        Some((sy * self.chunks_w + sx) as usize)
    }

    /// Tile (tx, ty), if there is one.
    #[inline]
    fn tile_at(&self, tx: i32, ty: i32) -> Option<&Arc<Tile>> {
        let chunk = self.chunks[self.chunk_index(tx, ty)?].as_deref()?;
        chunk.tiles[tile_in_chunk(tx, ty)].as_ref()
    }

    /// The tile holding `cell`, if there is one.
    #[inline]
    fn tile_of(&self, cell: Cell) -> Option<&Tile> {
        self.tile_at(cell.0 >> TILE_BITS, cell.1 >> TILE_BITS).map(|t| &**t)
    }

    /// Tile (tx, ty) to write, created if need be and un-shared (with its chunk)
    /// from any other grid; None outside the rectangle.
    #[inline]
    fn tile_mut(&mut self, tx: i32, ty: i32) -> Option<&mut Tile> {
        let i = self.chunk_index(tx, ty)?;
        Some(self.chunk_mut(i).tile_mut(tx, ty))
    }

    /// Chunk i to write, created if need be and un-shared from any other grid.
    #[inline]
    fn chunk_mut(&mut self, i: usize) -> &mut Chunk {
        Arc::make_mut(self.chunks[i].get_or_insert_with(|| Arc::new(Chunk::empty())))
    }

    /// Asks the CPU to start loading the bit masks of the tile holding `cell`, or
    /// with `row_of_cells` that cell's row of log-odds: a particle's tiles are
    /// mostly not in cache, and loads asked for together overlap where reading the
    /// cells one by one waits on each in turn. A hint: no effect on results.
    #[inline]
    pub fn prefetch(&self, cell: Cell, row_of_cells: bool) {
        #[cfg(target_arch = "x86_64")]
        if let Some(tile) = self.tile_of(cell) {
            if row_of_cells {
                safe_arch::prefetch_t0(&tile.cells[((cell.1 & TILE_MASK) as usize) << TILE_BITS]);
            } else {
                safe_arch::prefetch_t0(tile);
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (cell, row_of_cells);
    }

    /// Log-odds of a cell; 0.0 for cells never observed.
    #[inline]
    pub fn get(&self, cell: Cell) -> f32 {
        match self.tile_of(cell) {
            Some(tile) => tile.cells[(((cell.1 & TILE_MASK) as usize) << TILE_BITS) + (cell.0 & TILE_MASK) as usize],
            None => 0.0,
        }
    }

    /// Whether the chunk rectangle covers the cells from `min` to `max` (inclusive).
    #[inline]
    pub fn covers(&self, min: Cell, max: Cell) -> bool {
        let (cx_min, cy_min) = (min.0 >> CELL_TO_CHUNK, min.1 >> CELL_TO_CHUNK);
        let (cx_max, cy_max) = (max.0 >> CELL_TO_CHUNK, max.1 >> CELL_TO_CHUNK);
        self.chunks_w > 0
            && cx_min >= self.chunk_x0
            && cy_min >= self.chunk_y0
            && cx_max < self.chunk_x0 + self.chunks_w
            && cy_max < self.chunk_y0 + self.chunks_h
    }

    /// Makes sure the chunk rectangle covers the cells from `min` to `max` (inclusive).
    pub fn ensure_covers(&mut self, min: Cell, max: Cell) {
        if self.covers(min, max) {
            return;
        }
        let (cx_min, cy_min) = (min.0 >> CELL_TO_CHUNK, min.1 >> CELL_TO_CHUNK);
        let (cx_max, cy_max) = (max.0 >> CELL_TO_CHUNK, max.1 >> CELL_TO_CHUNK);
        let m = GROW_MARGIN_CHUNKS;
        let (nx0, ny0, nx1, ny1) = if self.chunks_w == 0 {
            (cx_min - m, cy_min - m, cx_max + m, cy_max + m)
        } else {
            let grow = |lo_req: i32, lo: i32| if lo_req < lo { lo_req - m } else { lo };
            let grow_hi = |hi_req: i32, hi: i32| if hi_req > hi { hi_req + m } else { hi };
            (
                grow(cx_min, self.chunk_x0),
                grow(cy_min, self.chunk_y0),
                grow_hi(cx_max, self.chunk_x0 + self.chunks_w - 1),
                grow_hi(cy_max, self.chunk_y0 + self.chunks_h - 1),
            )
        };
        let (new_w, new_h) = (nx1 - nx0 + 1, ny1 - ny0 + 1);
        let mut chunks: Vec<Option<Arc<Chunk>>> = vec![None; (new_w * new_h) as usize];
        for sy in 0..self.chunks_h {
            for sx in 0..self.chunks_w {
                let old = (sy * self.chunks_w + sx) as usize;
                let (cx, cy) = (self.chunk_x0 + sx, self.chunk_y0 + sy);
                let new = ((cy - ny0) * new_w + (cx - nx0)) as usize;
                chunks[new] = self.chunks[old].take();
            }
        }
        self.chunks = chunks;
        self.chunk_x0 = nx0;
        self.chunk_y0 = ny0;
        self.chunks_w = new_w;
        self.chunks_h = new_h;
    }

    /// Adds `delta` to a cell's log-odds and clamps it to [-clamp, clamp]. Grows the
    /// grid if needed; clones the tile first if another grid shares it.
    #[inline]
    pub fn add(&mut self, cell: Cell, delta: f32, clamp: f32) {
        let (tx, ty) = (cell.0 >> TILE_BITS, cell.1 >> TILE_BITS);
        if !self.covers(cell, cell) {
            self.ensure_covers(cell, cell);
        }
        let occupied_above = self.occupied_above;
        let Some(tile) = self.tile_mut(tx, ty) else { return }; // unreachable: covered just above
        let (col, row) = ((cell.0 & TILE_MASK) as usize, (cell.1 & TILE_MASK) as usize);
        let v = added(tile.cells[(row << TILE_BITS) + col], delta, clamp);
        tile.set(col, row, v, occupied_above, clamp);
    }

    /// Adds `delta` to each cell in turn, clamping to [-clamp, clamp]: the end points
    /// of a scan, when the map update marks no free space. Equal to `add_beam(c, c,
    /// delta, delta, clamp)` cell by cell, but it looks up (and un-shares) a tile once
    /// per run of consecutive cells inside it; neighbouring beams mostly end in the
    /// same tile. The cells must already be covered (`ensure_covers`); cells outside
    /// are skipped.
    pub fn add_points(&mut self, cells: impl IntoIterator<Item = Cell>, delta: f32, clamp: f32) {
        // A chunk of cells at a time: their rows are asked for first (`prefetch`).
        const CHUNK: usize = 32;
        let mut cells = cells.into_iter();
        let mut chunk = [(0, 0); CHUNK];
        loop {
            let mut n = 0;
            for (slot, cell) in chunk.iter_mut().zip(cells.by_ref()) {
                *slot = cell;
                n += 1;
            }
            for &cell in &chunk[..n] {
                self.prefetch(cell, true);
            }
            self.add_points_in_order(&chunk[..n], delta, clamp);
            if n < CHUNK {
                return;
            }
        }
    }

    fn add_points_in_order(&mut self, cells: &[Cell], delta: f32, clamp: f32) {
        let occupied_above = self.occupied_above;
        let mut current: Option<((i32, i32), &mut Tile)> = None;
        for &cell in cells {
            let t = (cell.0 >> TILE_BITS, cell.1 >> TILE_BITS);
            let (col, row) = ((cell.0 & TILE_MASK) as usize, (cell.1 & TILE_MASK) as usize);
            if current.as_ref().map(|(at, _)| *at) != Some(t) {
                // A cell that the add leaves as it is (held at the clamp) is not
                // written, so its tile is not un-shared for it.
                current = None;
                if let Some(tile) = self.tile_at(t.0, t.1) {
                    let old = tile.cells[(row << TILE_BITS) + col];
                    if added(old, delta, clamp) == old {
                        continue;
                    }
                }
                current = self.tile_mut(t.0, t.1).map(|tile| (t, tile));
            }
            let Some((_, tile)) = current.as_mut() else { continue };
            let v = added(tile.cells[(row << TILE_BITS) + col], delta, clamp);
            tile.set(col, row, v, occupied_above, clamp);
        }
    }

    /// Adds `free` to every cell from `from` (included) to `to` (excluded) along a
    /// Bresenham line, then `end` to `to`, clamping to [-clamp, clamp]: one beam of
    /// the map update. Equal to calling `add` cell by cell, but it looks up (and
    /// un-shares) a tile once per run of cells inside it. The cells must already be
    /// covered (`ensure_covers`); cells outside are skipped.
    pub fn add_beam(&mut self, from: Cell, to: Cell, free: f32, end: f32, clamp: f32) {
        let rows = 0..self.chunks_h;
        self.band(rows).add_beam(from, to, free, end, clamp);
    }

    /// The chunk rows `rows` (counted from the rectangle's first) to write beams into.
    fn band(&mut self, rows: Range<i32>) -> GridBand<'_> {
        let w = self.chunks_w as usize;
        let chunks = &mut self.chunks[rows.start as usize * w..rows.end as usize * w];
        GridBand {
            chunks,
            rows,
            x0: self.chunk_x0,
            y0: self.chunk_y0,
            w: self.chunks_w,
            h: self.chunks_h,
            occupied_above: self.occupied_above,
        }
    }

    /// The rectangle cut into bands of whole chunk rows, one band per entry of
    /// `rows_per_band` (which must sum to at most `chunk_rows()`), to be written
    /// side by side from several threads: each band takes only the cells in its rows.
    pub fn bands_mut(&mut self, rows_per_band: &[usize]) -> Vec<GridBand<'_>> {
        let (w, occupied_above) = (self.chunks_w as usize, self.occupied_above);
        let (x0, y0, cw, ch) = (self.chunk_x0, self.chunk_y0, self.chunks_w, self.chunks_h);
        let mut rest: &mut [Option<Arc<Chunk>>] = &mut self.chunks;
        let mut start = 0i32;
        let mut bands = Vec::with_capacity(rows_per_band.len());
        for &n in rows_per_band {
            let (chunks, tail) = std::mem::take(&mut rest).split_at_mut(n * w);
            rest = tail;
            bands.push(GridBand { chunks, rows: start..start + n as i32, x0, y0, w: cw, h: ch, occupied_above });
            start += n as i32;
        }
        bands
    }

    /// Rows of chunks in the rectangle, and the cell row of the first's bottom.
    pub fn chunk_rows(&self) -> (usize, i32) {
        (self.chunks_h as usize, self.chunk_y0 << CELL_TO_CHUNK)
    }

    /// The tiles this grid holds, with their tile coordinates.
    fn tiles(&self) -> impl Iterator<Item = ((i32, i32), &Arc<Tile>)> + '_ {
        self.chunks.iter().enumerate().filter_map(|(i, c)| Some((i, c.as_deref()?))).flat_map(move |(i, chunk)| {
            let (cx, cy) = (self.chunk_x0 + i as i32 % self.chunks_w, self.chunk_y0 + i as i32 / self.chunks_w);
            chunk.tiles.iter().enumerate().filter_map(move |(j, t)| {
                let (tx, ty) = ((cx << CHUNK_BITS) + (j % CHUNK_SIZE) as i32, (cy << CHUNK_BITS) + (j / CHUNK_SIZE) as i32);
                Some(((tx, ty), t.as_ref()?))
            })
        })
    }

    /// The cells above the occupied threshold, tile by tile (from the bit masks).
    pub fn occupied_cells(&self) -> impl Iterator<Item = Cell> + '_ {
        self.tiles().flat_map(|((tx, ty), tile)| {
            let (x0, y0) = (tx << TILE_BITS, ty << TILE_BITS);
            tile.occupied.iter().enumerate().flat_map(move |(row, &bits)| {
                (0..TILE_SIZE as i32).filter(move |col| bits >> col & 1 == 1).map(move |col| (x0 + col, y0 + row as i32))
            })
        })
    }

    /// Number of tiles this grid holds.
    pub fn tile_count(&self) -> usize {
        self.tiles().count()
    }

    /// Whether the tile holding `cell` is the very same allocation in both grids.
    pub fn shares_tile_with(&self, other: &TiledGrid, cell: Cell) -> bool {
        let (tx, ty) = (cell.0 >> TILE_BITS, cell.1 >> TILE_BITS);
        matches!((self.tile_at(tx, ty), other.tile_at(tx, ty)), (Some(a), Some(b)) if Arc::ptr_eq(a, b))
    }

    /// The box of the observed cells: its lowest cell, width and height; None when no
    /// cell is observed. From the tiles' bit masks, without reading a cell.
    pub fn observed_box(&self) -> Option<(Cell, usize, usize)> {
        let (mut lo, mut hi) = ((i32::MAX, i32::MAX), (i32::MIN, i32::MIN));
        for ((tx, ty), tile) in self.tiles() {
            for (row, &bits) in tile.known.iter().enumerate().filter(|(_, &bits)| bits != 0) {
                let (x0, y) = (tx << TILE_BITS, (ty << TILE_BITS) + row as i32);
                lo = (lo.0.min(x0 + bits.trailing_zeros() as i32), lo.1.min(y));
                hi = (hi.0.max(x0 + TILE_MASK - bits.leading_zeros() as i32), hi.1.max(y));
            }
        }
        (lo.0 != i32::MAX).then(|| (lo, (hi.0 - lo.0 + 1) as usize, (hi.1 - lo.1 + 1) as usize))
    }

    /// Rows `rows` of the `width` cells from `lo` rightwards, counted up from `lo`'s
    /// row, as one row-major array of log-odds (0.0 for unknown): a band of a map
    /// too large to hold whole (fr-clinic's is 52 million cells). Copied a tile row
    /// at a time.
    pub fn dense_rows(&self, lo: Cell, width: usize, rows: Range<usize>) -> Vec<f32> {
        let mut out = vec![0.0f32; width * rows.len()];
        if width == 0 {
            return out;
        }
        let x_end = lo.0 + width as i32; // exclusive
        for (band_row, out_row) in rows.zip(out.chunks_exact_mut(width)) {
            let y = lo.1 + band_row as i32;
            let mut x = lo.0;
            while x < x_end {
                let tile_x0 = x & !TILE_MASK;
                let stop = (tile_x0 + TILE_SIZE as i32).min(x_end);
                if let Some(tile) = self.tile_of((x, y)) {
                    let at = ((y & TILE_MASK) as usize) << TILE_BITS;
                    let cells = &tile.cells[at + (x - tile_x0) as usize..at + (stop - tile_x0) as usize];
                    out_row[(x - lo.0) as usize..(stop - lo.0) as usize].copy_from_slice(cells);
                }
                x = stop;
            }
        }
        out
    }

    /// The observed part of the grid as a dense row-major array of log-odds
    /// (row 0 = lowest y), cropped to observed cells. Returns the array, its width and
    /// height, and the cell of element (0, 0). Empty grid: width = height = 0.
    pub fn to_dense(&self) -> (Vec<f32>, usize, usize, Cell) {
        match self.observed_box() {
            Some((lo, w, h)) => (self.dense_rows(lo, w, 0..h), w, h, lo),
            None => (Vec::new(), 0, 0, (0, 0)),
        }
    }

    /// Memory figures for a set of grids (for example, all particles of a filter).
    pub fn memory<'a>(grids: impl IntoIterator<Item = &'a TiledGrid>) -> GridMemory {
        let mut seen: HashSet<*const Tile> = HashSet::new();
        let mut shared: HashSet<*const Tile> = HashSet::new();
        let mut chunks: HashSet<*const Chunk> = HashSet::new();
        let mut m = GridMemory::default();
        for g in grids {
            m.slot_bytes += g.chunks.len() * std::mem::size_of::<Option<Arc<Chunk>>>();
            chunks.extend(g.chunks.iter().flatten().map(Arc::as_ptr));
            for (_, tile) in g.tiles() {
                m.tile_refs += 1;
                let p = Arc::as_ptr(tile);
                if !seen.insert(p) {
                    shared.insert(p);
                }
            }
        }
        m.slot_bytes += chunks.len() * std::mem::size_of::<Chunk>();
        m.unique_tiles = seen.len();
        m.shared_tiles = shared.len();
        m.tile_bytes = m.unique_tiles * std::mem::size_of::<Tile>();
        m
    }
}

/// Whole rows of a grid's chunks, to write beams into: the whole rectangle
/// (`TiledGrid::add_beam`) or one band of it while other threads write the others
/// (`TiledGrid::bands_mut`).
pub struct GridBand<'a> {
    /// The rows' chunk slots, row-major.
    chunks: &'a mut [Option<Arc<Chunk>>],
    /// Which chunk rows of the rectangle these are.
    rows: Range<i32>,
    /// The whole rectangle: its first chunk and its size in chunks.
    x0: i32,
    y0: i32,
    w: i32,
    h: i32,
    occupied_above: f32,
}

impl GridBand<'_> {
    /// The cell rows (y) this band holds, end excluded.
    pub fn cell_rows(&self) -> Range<i32> {
        (self.y0 + self.rows.start) << CELL_TO_CHUNK..(self.y0 + self.rows.end) << CELL_TO_CHUNK
    }

    /// `TiledGrid::add_beam`, for the beam's cells in this band's rows: the others
    /// are jumped over (a beam that never enters the band is not walked).
    pub fn add_beam(&mut self, from: Cell, to: Cell, free: f32, end: f32, clamp: f32) {
        let cell_rows = self.cell_rows();
        if from.1.max(to.1) < cell_rows.start || from.1.min(to.1) >= cell_rows.end {
            return;
        }
        let occupied_above = self.occupied_above;
        // Whether a free add leaves a cell at the floor (-clamp) as it is: then a tile
        // all at the floor that the beam only crosses changes nowhere.
        let free_keeps_floor = added(-clamp, free, clamp) == -clamp;
        let mut line = Line::new(from, to);
        let (x0, y0, w, h, rows) = (self.x0, self.y0, self.w, self.h, self.rows.clone());
        let chunks = &mut *self.chunks;
        loop {
            let (tx, ty) = (line.x >> TILE_BITS, line.y >> TILE_BITS);
            let (cx, cy) = ((tx >> CHUNK_BITS) - x0, (ty >> CHUNK_BITS) - y0);
            if cx < 0 || cy < 0 || cx >= w || cy >= h {
                return;
            }
            if !rows.contains(&cy) {
                // Not this band's: past it for good, or not there yet. If not yet, the
                // beam, which reaches into the band's rows (above), leaves this chunk
                // row before its end: jump to the next row.
                if (line.sy > 0) == (cy >= rows.end) {
                    return;
                }
                let row_lo = (cy + y0) << CELL_TO_CHUNK;
                line.leave_box((i32::MIN, row_lo), (i32::MAX, row_lo + CHUNK_CELLS - 1));
                continue;
            }
            let index = ((cy - rows.start) * w + cx) as usize;
            let in_tile = |(x, y): Cell| (x >> TILE_BITS, y >> TILE_BITS) == (tx, ty);
            let chunk = chunks[index].as_deref();
            // 1. A tile all at the floor, which the beam crosses without ending in it,
            //    stays as it is: jump to where the beam leaves it. (Open space seen
            //    again and again: half the cells the simulated teams' beams cross,
            //    docs/benchmarks.md.)
            if free_keeps_floor && chunk.is_some_and(|c| c.tile_at_floor(tx, ty, clamp)) && !in_tile(to) {
                let lo = (tx << TILE_BITS, ty << TILE_BITS);
                line.leave_box(lo, (lo.0 + TILE_MASK, lo.1 + TILE_MASK));
                continue;
            }
            // 2. Read the tile first: a cell that the add leaves as it is (one held at
            //    the clamp) needs no write, so a tile whose cells along the line all
            //    stay is not un-shared from the grids that share it.
            if let Some(tile) = chunk.and_then(|c| c.tiles[tile_in_chunk(tx, ty)].as_deref()) {
                let mut left_tile = false;
                loop {
                    let last = line.at() == to;
                    let old = tile.cells[(((line.y & TILE_MASK) as usize) << TILE_BITS) + (line.x & TILE_MASK) as usize];
                    // (A free add, < 0, leaves exactly the cells at the floor as they are.)
                    let stays = if last {
                        added(old, end, clamp) == old
                    } else if free < 0.0 {
                        old == -clamp
                    } else {
                        added(old, free, clamp) == old
                    };
                    if !stays {
                        break;
                    }
                    if last {
                        return;
                    }
                    line.step();
                    if !in_tile(line.at()) {
                        left_tile = true;
                        break;
                    }
                }
                if left_tile {
                    continue;
                }
            }
            // 3. Write the rest of the line in this tile, its chunk and it un-shared,
            //    and mark the tile if that left it all at the floor.
            let chunk = Arc::make_mut(chunks[index].get_or_insert_with(|| Arc::new(Chunk::empty())));
            let tile = chunk.tile_mut(tx, ty);
            let ended = loop {
                let last = line.at() == to;
                let (col, row) = ((line.x & TILE_MASK) as usize, (line.y & TILE_MASK) as usize);
                let v = added(tile.cells[(row << TILE_BITS) + col], if last { end } else { free }, clamp);
                tile.set(col, row, v, occupied_above, clamp);
                if last {
                    break true;
                }
                line.step();
                if !in_tile(line.at()) {
                    break false;
                }
            };
            chunk.mark_if_at_floor(tx, ty, clamp);
            if ended {
                return;
            }
        }
    }
}

/// The Bresenham walk of a beam from one cell to another (all octants, each step
/// to one of the 8 neighbours), a cell at a time or a box at a time.
#[derive(Clone, Copy, Debug)]
struct Line {
    x: i32,
    y: i32,
    /// |to.x - from.x| and -|to.y - from.y|.
    dx: i32,
    dy: i32,
    sx: i32,
    sy: i32,
    err: i32,
}

impl Line {
    fn new(from: Cell, to: Cell) -> Self {
        let dx = (to.0 - from.0).abs();
        let dy = -(to.1 - from.1).abs();
        let sx = if from.0 < to.0 { 1 } else { -1 };
        let sy = if from.1 < to.1 { 1 } else { -1 };
        Line { x: from.0, y: from.1, dx, dy, sx, sy, err: dx + dy }
    }

    #[inline]
    fn at(&self) -> Cell {
        (self.x, self.y)
    }

    /// One cell on.
    #[inline]
    fn step(&mut self) {
        let e2 = 2 * self.err;
        if e2 >= self.dy {
            self.err += self.dy;
            self.x += self.sx;
        }
        if e2 <= self.dx {
            self.err += self.dx;
            self.y += self.sy;
        }
    }

    /// As many steps as take the walk out of the box [lo, hi] it is in (both corners
    /// included), at once; the line must leave the box before its end, if it has one.
    ///
    /// Along the major axis every step moves one cell; along the minor one the error
    /// term stays in a window one major span wide, so the minor moves after k steps
    /// are a floor division: for x major (dx >= |dy|) err lies in (dx/2 - |dy|,
    /// 3dx/2 - |dy|] and m(k) = floor((3dx - 2|dy| - 2(err - k|dy|)) / 2dx); for y major
    /// err lies in [dx - 3|dy|/2, dx - |dy|/2) and m(k) = floor((2(err + k dx) - 2dx +
    /// 3|dy|) / 2|dy|). The walk leaves across the major axis' side if the minor moves
    /// by then stay inside; otherwise at the fewest steps that make them leave.
    #[inline]
    fn leave_box(&mut self, lo: Cell, hi: Cell) {
        let (dx, ady, err) = (i64::from(self.dx), -i64::from(self.dy), i64::from(self.err));
        // Cells to go, along each axis, until the first one outside the box.
        let to_go = |at: i32, s: i32, lo: i32, hi: i32| {
            let (at, lo, hi) = (i64::from(at), i64::from(lo), i64::from(hi));
            if s > 0 {
                hi - at + 1
            } else {
                at - lo + 1
            }
        };
        let (nx, ny) = (to_go(self.x, self.sx, lo.0, hi.0), to_go(self.y, self.sy, lo.1, hi.1));
        let ceil_div = |a: i64, b: i64| -(-a).div_euclid(b);
        if dx >= ady {
            // Every step moves x; m(k) moves of y.
            let m = |k: i64| (3 * dx - 2 * ady - 2 * (err - k * ady)).div_euclid(2 * dx);
            let (k, m) = match m(nx) {
                m if m < ny => (nx, m),
                _ => (ceil_div(2 * ny * dx - 3 * dx + 2 * ady + 2 * err, 2 * ady), ny),
            };
            self.x += (k as i32) * self.sx;
            self.y += (m as i32) * self.sy;
            self.err = (err - k * ady + m * dx) as i32;
        } else {
            // Every step moves y; m(k) moves of x.
            let m = |k: i64| (2 * (err + k * dx) - 2 * dx + 3 * ady).div_euclid(2 * ady);
            let (k, m) = match m(ny) {
                m if m < nx => (ny, m),
                _ => (ceil_div(2 * nx * ady - 3 * ady + 2 * dx - 2 * err, 2 * dx), nx),
            };
            self.y += (k as i32) * self.sy;
            self.x += (m as i32) * self.sx;
            self.err = (err + k * dx - m * ady) as i32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn unknown_cells_read_zero() {
        let g = TiledGrid::new(0.05);
        assert_eq!(g.get((0, 0)), 0.0);
        assert_eq!(g.get((-1000, 5000)), 0.0);
        assert!(g.observed_box().is_none());
    }

    #[test]
    fn grows_in_every_direction_and_keeps_values() {
        let mut g = TiledGrid::new(0.1);
        let cells = [(0, 0), (500, 3), (-700, -20), (4, -900), (-3, 1200)];
        for (i, &c) in cells.iter().enumerate() {
            g.add(c, 1.0 + i as f32, 10.0);
        }
        for (i, &c) in cells.iter().enumerate() {
            assert_eq!(g.get(c), 1.0 + i as f32, "cell {c:?}");
        }
        assert_eq!(g.tile_count(), cells.len());
    }

    #[test]
    fn clamps_log_odds() {
        let mut g = TiledGrid::new(0.05);
        for _ in 0..100 {
            g.add((3, 3), 1.0, 5.0);
        }
        assert_eq!(g.get((3, 3)), 5.0);
    }

    #[test]
    fn copy_shares_tiles_and_write_isolates_one_tile() {
        let mut a = TiledGrid::new(0.05);
        for x in -100..100 {
            a.add((x, 7), 0.5, 5.0);
        }
        let tiles_before = a.tile_count();
        let mut b = a.clone();
        // Copying shares every tile.
        assert_eq!(TiledGrid::memory([&a, &b]).unique_tiles, tiles_before);
        assert!(b.shares_tile_with(&a, (50, 7)));
        // Writing to the copy clones only the tile it touches.
        b.add((50, 7), 2.0, 5.0);
        assert_eq!(a.get((50, 7)), 0.5, "the original is untouched");
        assert_eq!(b.get((50, 7)), 2.5);
        assert!(!b.shares_tile_with(&a, (50, 7)));
        assert!(b.shares_tile_with(&a, (-50, 7)));
        let mem = TiledGrid::memory([&a, &b]);
        assert_eq!(mem.unique_tiles, tiles_before + 1);
        assert_eq!(mem.shared_tiles, tiles_before - 1);
    }

    #[test]
    fn a_copy_shares_chunks_and_a_write_unshares_one_chunk() {
        // Tiles over 40 × 40 m in one grid: its copy holds one pointer per chunk,
        // and a write to the copy copies one chunk's slots and one tile.
        let mut a = TiledGrid::new(0.05);
        for i in -400..400 {
            a.add((i, i), 0.5, 5.0);
            a.add((i, -i), 0.5, 5.0);
        }
        let b = a.clone();
        let mut c = a.clone();
        c.add((3, 3), 1.0, 5.0);
        let one = TiledGrid::memory([&a]);
        let three = TiledGrid::memory([&a, &b, &c]);
        assert_eq!(three.unique_tiles, one.unique_tiles + 1);
        let chunk_vec = a.chunks.len() * std::mem::size_of::<Option<Arc<Chunk>>>();
        assert_eq!(three.slot_bytes, one.slot_bytes + 2 * chunk_vec + std::mem::size_of::<Chunk>());
        assert!(c.shares_tile_with(&a, (300, 300)) && !c.shares_tile_with(&a, (3, 3)));
        assert_eq!(a.get((3, 3)), 0.5);
        assert_eq!(c.get((3, 3)), 1.5);
    }

    #[test]
    fn dense_export_crops_to_observed_cells() {
        let mut g = TiledGrid::new(0.05);
        g.add((-3, 2), 1.0, 5.0);
        g.add((4, 5), -1.0, 5.0);
        let (data, w, h, origin) = g.to_dense();
        assert_eq!((w, h, origin), (8, 4, (-3, 2)));
        assert_eq!(data[0], 1.0);
        assert_eq!(data[3 * w + 7], -1.0);
    }

    #[test]
    fn a_band_of_rows_is_the_dense_maps_rows() {
        // Cells scattered over tiles on both sides of zero, some tiles never touched.
        let mut g = TiledGrid::new(0.05);
        for i in 0..500 {
            g.add((i * 37 % 101 - 50, i * 11 % 83 - 41), if i % 4 == 0 { 0.85 } else { -0.4 }, 6.0);
        }
        let (lo, w, h) = g.observed_box().unwrap();
        let mut slow = Vec::new();
        for y in lo.1..lo.1 + h as i32 {
            for x in lo.0..lo.0 + w as i32 {
                slow.push(g.get((x, y)));
            }
        }
        // The box is the observed cells' own: its edge rows and columns hold one.
        assert!(slow[..w].iter().any(|&v| v != 0.0) && slow[(h - 1) * w..].iter().any(|&v| v != 0.0));
        assert!((0..h).any(|r| slow[r * w] != 0.0) && (0..h).any(|r| slow[r * w + w - 1] != 0.0));
        assert_eq!(g.to_dense(), (slow.clone(), w, h, lo));
        for (a, b) in [(0, 1), (3, 20), (17, h), (h, h)] {
            assert_eq!(g.dense_rows(lo, w, a..b), slow[a * w..b * w]);
        }
        // A box wider than the grid reads unknown beyond it.
        let wide = g.dense_rows((lo.0 - 5, lo.1), w + 10, 0..1);
        assert_eq!(&wide[5..5 + w], &slow[..w]);
        assert!(wide[..5].iter().chain(&wide[5 + w..]).all(|&v| v == 0.0));
        assert_eq!(TiledGrid::new(0.05).observed_box(), None);
    }

    #[test]
    fn the_bit_masks_agree_with_the_log_odds() {
        let mut g = TiledGrid::with_threshold(0.05, 0.5);
        for i in 0..3000 {
            let c = (i * 7 % 61 - 30, i * 13 % 47 - 23);
            g.add(c, if i % 3 == 0 { 0.85 } else { -0.4 }, 6.0);
        }
        g.ensure_covers((-40, -40), (40, 40));
        g.add_beam((-35, -30), (33, 29), -0.4, 0.85, 6.0);
        let mut seen = [0; 3];
        for y in -45..45 {
            for x in -45..45 {
                let l = g.get((x, y));
                let want = if l == 0.0 {
                    CellState::Unknown
                } else if l > 0.5 {
                    CellState::Occupied
                } else {
                    CellState::Free
                };
                assert_eq!(g.state((x, y)), want, "cell ({x}, {y}) at {l}");
                seen[want as usize] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n > 50), "{seen:?}");
        // And each tile's count of cells at the floor, which beams jump across by.
        for (_, tile) in g.tiles() {
            assert_eq!(tile.floor, -6.0);
            assert_eq!(usize::from(tile.at_floor), tile.cells.iter().filter(|&&c| c == -6.0).count());
        }
    }

    #[test]
    fn beams_across_tiles_at_the_floor_equal_cell_by_cell_adds() {
        // Open space seen so often that whole tiles sit at the free clamp, walls at
        // its edge; then beams from inside it, some ending in it, some on the walls,
        // some starting in a tile at the floor, at every angle.
        let (free, occupied, clamp) = (-0.4, 0.85, 2.0);
        let mut a = TiledGrid::new(0.05);
        a.ensure_covers((-120, -120), (120, 120));
        for _ in 0..6 {
            for y in -70..70 {
                a.add_beam((-70, y), (69, y), free, free, clamp);
            }
        }
        for i in -70..70 {
            for c in [(i, -71), (i, 70), (-71, i), (70, i)] {
                a.add(c, occupied, clamp);
            }
        }
        let marked = |g: &TiledGrid| {
            let mut n = 0;
            for ((tx, ty), tile) in g.tiles() {
                if g.chunks[g.chunk_index(tx, ty).unwrap()].as_deref().unwrap().tile_at_floor(tx, ty, clamp) {
                    assert!(tile.all_at_floor(clamp), "tile ({tx}, {ty}) marked but not all at the floor");
                    n += 1;
                }
            }
            n
        };
        let before = marked(&a);
        assert!(before >= 64, "{before} tiles marked at the floor");
        // A mark stays true through writes of every kind to marked tiles.
        let mut c = a.clone();
        c.add((3, 3), occupied, clamp);
        c.add_points((-60..60).map(|i| (i, -i)), occupied, clamp);
        c.add_beam((-60, 50), (60, 50), occupied, occupied, clamp);
        let after = marked(&c);
        assert!(after < before - 16 && after > 16, "{before} tiles marked, then {after}");
        let mut b = a.clone();
        for k in 0..360 {
            let angle = f64::from(k) * std::f64::consts::TAU / 360.0;
            let from = ((k % 7) * 3 - 9, (k % 5) * 4 - 8);
            for range in [30.0, 64.0, 100.0] {
                let to = (from.0 + (range * angle.cos()).round() as i32, from.1 + (range * angle.sin()).round() as i32);
                a.add_beam(from, to, free, occupied, clamp);
                crate::models::mapping::trace(from, to, |c| b.add(c, free, clamp));
                b.add(to, occupied, clamp);
            }
        }
        for y in -120..=120 {
            for x in -120..=120 {
                assert_eq!(a.get((x, y)), b.get((x, y)), "cell ({x}, {y})");
                assert_eq!(a.state((x, y)), b.state((x, y)), "cell ({x}, {y})");
            }
        }
    }

    #[test]
    fn a_beam_equals_cell_by_cell_adds() {
        let mut a = TiledGrid::new(0.05);
        for i in 0..200 {
            a.add((i * 7 % 90 - 45, i * 11 % 70 - 35), 1.0, 5.0);
        }
        // Occupied cells (threshold 0.5) that the row beam below makes free.
        for x in (-30..30).step_by(2) {
            a.add((x, -1), 0.7, 5.0);
        }
        let mut b = a.clone();
        let beams = [((0, 0), (80, -37)), ((-3, 5), (-90, 60)), ((10, 10), (10, 10)), ((-33, -1), (31, -1)), ((5, -70), (5, 70))];
        for &(from, to) in &beams {
            a.ensure_covers((from.0.min(to.0), from.1.min(to.1)), (from.0.max(to.0), from.1.max(to.1)));
            a.add_beam(from, to, -0.4, 0.85, 5.0);
            crate::models::mapping::trace(from, to, |c| b.add(c, -0.4, 5.0));
            b.add(to, 0.85, 5.0);
        }
        // The values, and the bit masks the sensor model reads.
        for y in -80..80 {
            for x in -100..100 {
                assert_eq!(a.get((x, y)), b.get((x, y)), "cell ({x}, {y})");
                assert_eq!(a.state((x, y)), b.state((x, y)), "cell ({x}, {y})");
            }
        }
    }

    #[test]
    fn a_write_that_leaves_every_cell_as_it_is_leaves_the_tile_shared() {
        let mut a = TiledGrid::new(0.05);
        a.ensure_covers((0, 0), (60, 0));
        // Cells 0..40 held at the clamp of free, cell 40 at the clamp of occupied.
        for _ in 0..20 {
            a.add_beam((0, 0), (40, 0), -0.4, 0.85, 5.0);
        }
        let copy = a.clone();
        a.add_beam((0, 0), (40, 0), -0.4, 0.85, 5.0);
        a.add_points([(40, 0)], 0.85, 5.0);
        a.add_points([(3, 0)], -0.4, 5.0);
        for x in [0, 20, 40] {
            assert!(a.shares_tile_with(&copy, (x, 0)), "tile of cell {x} un-shared by writes that change nothing");
        }
        // A beam one cell longer changes cell 40 (and 41): only their tile is copied.
        let mut by_cell = a.clone();
        a.add_beam((0, 0), (41, 0), -0.4, 0.85, 5.0);
        crate::models::mapping::trace((0, 0), (41, 0), |c| by_cell.add(c, -0.4, 5.0));
        by_cell.add((41, 0), 0.85, 5.0);
        assert!(a.shares_tile_with(&copy, (0, 0)) && a.shares_tile_with(&copy, (20, 0)));
        assert!(!a.shares_tile_with(&copy, (40, 0)));
        for x in 0..60 {
            assert_eq!(a.get((x, 0)), by_cell.get((x, 0)), "cell {x}");
            assert_eq!(a.state((x, 0)), by_cell.state((x, 0)), "cell {x}");
        }
        assert_eq!(copy.get((40, 0)), 5.0, "the copy keeps its cells");
    }

    #[test]
    fn points_equal_cell_by_cell_adds_and_leave_a_copy_alone() {
        let mut a = TiledGrid::new(0.05);
        for i in 0..200 {
            a.add((i * 7 % 90 - 45, i * 11 % 70 - 35), 1.0, 5.0);
        }
        let original = a.clone();
        let before = original.to_dense();
        let mut b = a.clone();
        // Runs inside one tile, jumps between tiles, a cell twice, one outside.
        let cells: Vec<Cell> =
            (0..120).map(|i| ((i * 3 % 40) - 20, (i / 7) - 8)).chain([(1, 1), (1, 1), (-44, 30), (500, 500)]).collect();
        a.ensure_covers((-45, -35), (45, 35));
        b.ensure_covers((-45, -35), (45, 35));
        a.add_points(cells.iter().copied(), 0.85, 2.0);
        for &c in &cells {
            b.add_beam(c, c, 0.85, 0.85, 2.0);
        }
        for y in -40..40 {
            for x in -50..50 {
                assert_eq!(a.get((x, y)), b.get((x, y)), "cell ({x}, {y})");
                assert_eq!(a.state((x, y)), b.state((x, y)), "cell ({x}, {y})");
            }
        }
        assert_eq!(a.get((500, 500)), 0.0, "a cell outside the covered area is skipped");
        assert_ne!(a.get((1, 1)), original.get((1, 1)));
        // The copy taken before shares tiles with `a`; it must not see the writes.
        assert_eq!(original.to_dense(), before);
    }

    #[test]
    fn beams_written_band_by_band_are_the_beams_written_whole() {
        // Six chunk rows, cut into bands of 1, 2 and 3 rows; beams at every angle
        // across them, long and short, some ending outside the rectangle's rows.
        let mut whole = TiledGrid::new(0.05);
        whole.ensure_covers((-300, -700), (300, 700));
        let mut banded = whole.clone();
        let (rows, _) = whole.chunk_rows();
        let parts = [1, 2, rows - 3];
        let mut beams = Vec::new();
        for k in 0..720 {
            let angle = f64::from(k) * std::f64::consts::TAU / 720.0;
            let from = ((k % 11) * 20 - 100, (k % 13) * 90 - 560);
            let range = [40.0, 300.0, 900.0][k as usize % 3];
            beams.push((from, (from.0 + (range * angle.cos()).round() as i32, from.1 + (range * angle.sin()).round() as i32)));
        }
        for &(from, to) in &beams {
            whole.add_beam(from, to, -0.4, 0.85, 5.0);
        }
        for band in &mut banded.bands_mut(&parts) {
            for &(from, to) in &beams {
                band.add_beam(from, to, -0.4, 0.85, 5.0);
            }
        }
        let (lo, w, h) = whole.observed_box().unwrap();
        assert!(h > 5 * CHUNK_CELLS as usize, "the beams span the bands");
        assert_eq!(banded.dense_rows(lo, w, 0..h), whole.dense_rows(lo, w, 0..h));
    }

    proptest! {
        #[test]
        fn leaving_a_box_at_once_is_stepping_out_of_it(
            from in (-200i32..200, -200i32..200),
            to in (-200i32..200, -200i32..200),
            steps in 0usize..400,
            below in (0i32..40, 0i32..40),
            above in (0i32..40, 0i32..40),
        ) {
            // Walk a while, then take a box around where the walk is that the line's
            // end lies outside of.
            let mut walk = Line::new(from, to);
            for _ in 0..steps {
                if walk.at() == to { break; }
                walk.step();
            }
            let (lo, hi) = ((walk.x - below.0, walk.y - below.1), (walk.x + above.0, walk.y + above.1));
            let inside = |(x, y): Cell| (lo.0..=hi.0).contains(&x) && (lo.1..=hi.1).contains(&y);
            prop_assume!(!inside(to));
            let mut jump = walk;
            jump.leave_box(lo, hi);
            while inside(walk.at()) { walk.step(); }
            prop_assert_eq!((jump.at(), jump.err), (walk.at(), walk.err));
        }

        #[test]
        fn writes_to_a_copy_never_reach_the_original(
            writes in proptest::collection::vec((-300i32..300, -300i32..300, -2.0f32..2.0), 1..60),
            later in proptest::collection::vec((-300i32..300, -300i32..300, -2.0f32..2.0), 1..60),
        ) {
            let mut a = TiledGrid::new(0.05);
            for &(x, y, d) in &writes { a.add((x, y), d, 5.0); }
            let snapshot: Vec<f32> = later.iter().map(|&(x, y, _)| a.get((x, y))).collect();
            let mut b = a.clone();
            for &(x, y, d) in &later { b.add((x, y), d, 5.0); }
            for (i, &(x, y, _)) in later.iter().enumerate() {
                prop_assert_eq!(a.get((x, y)), snapshot[i]);
            }
        }
    }
}
