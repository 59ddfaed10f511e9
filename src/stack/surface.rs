//! Surface analysis (paper sections II, IV and the pre-sorting of section V):
//! per facet its z-span, `|n_z|` and area, computed from the vertices (stored
//! STL normals are never trusted), sorted by the facet's lowest z.

use glam::DVec3;

use crate::mesh::Mesh;

/// What adaptive slicing needs to know about one facet.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Facet {
    /// Lowest z of the facet's vertices, mm.
    pub z_min: f64,
    /// Highest z of the facet's vertices, mm.
    pub z_max: f64,
    /// `|n_z|` of the unit normal (`sin θ` in the paper): 0 vertical, 1 horizontal.
    pub n_z: f64,
    /// Facet area, mm².
    pub area: f64,
}

/// The facets of a mesh, sorted by `z_min` (ties in mesh order), with zero-area
/// facets left out: they have no normal and no surface to protect.
#[derive(Clone, Debug, Default)]
pub struct Surface {
    /// Sorted facets.
    pub facets: Vec<Facet>,
    /// Height of the mesh; facet z values are shifted so the lowest vertex is at 0.
    pub height: f64,
    /// Number of zero-area facets that were dropped.
    pub degenerate: usize,
    /// The flat facets' levels, noted by the sort's last pass over every
    /// facet (see [`Surface::flat_levels`]).
    flat_levels: Option<FlatLevels>,
}

/// The levels of a surface's flat facets in facet order (see
/// [`crate::flats::level`]), and the facet array they were noted from.
#[derive(Clone, Debug)]
struct FlatLevels {
    of: (usize, usize),
    levels: Vec<(f64, f64)>,
}

impl Surface {
    /// Analyses a mesh, sorted by `z_min` (a total order, so the result does
    /// not depend on how the work is split). Small meshes take one pass into
    /// per-facet records and a bucket sort of those (`Surface::from_parts`).
    /// Above `PARALLEL` facets two threads analyse the halves. Above
    /// `KEYS_FIRST` facets the records are never held in mesh order:
    /// two threads first keep only each triangle's sort key (4 bytes instead
    /// of a 32-byte [`Facet`]), and after the counting sort two threads
    /// analyse the triangles again straight into their sorted slots. On 10M
    /// facets that is 320 MB less fresh memory (page faults were a quarter
    /// of the time) for a second cross product per facet.
    pub fn new(mesh: &Mesh) -> Surface {
        let tris = &mesh.triangles;
        if tris.len() <= PARALLEL {
            return Surface::from_parts(vec![analyse(tris)]);
        }
        if tris.len() <= KEYS_FIRST {
            let (a, b) = tris.split_at(tris.len() / 2);
            let (ra, rb) = crate::cores::join(|| analyse(a), || analyse(b));
            return Surface::from_parts(vec![ra, rb]);
        }
        Surface::by_keys(tris)
    }

    /// [`Surface::new`] for large meshes: sort keys first, then analyse into
    /// the sorted slots (two threads for each).
    fn by_keys(tris: &[[DVec3; 3]]) -> Surface {
        let (a, b) = tris.split_at(tris.len() / 2);
        let (mut ka, mut kb) = crate::cores::join(|| sort_keys(a), || sort_keys(b));
        let ZRange {
            bottom,
            top,
            degenerate,
        } = ka.range.and(kb.range);
        if !bottom.is_finite() {
            return Surface::default();
        }
        let span = top - bottom;
        let n = tris.len() - degenerate;
        if span.is_nan() || span <= 0.0 {
            // A flat mesh: every key is the same bucket.
            return Surface::from_parts(vec![analyse(tris)]);
        }
        let buckets = Buckets::new(bottom, span, n);
        // f32 rounding is monotone, so the buckets of the f32 keys are in
        // z_min order up to neighbouring buckets, which `finish_sort` puts
        // in exact order like any other tie.
        let digit = |k: &mut u32| {
            if *k != DEGENERATE {
                *k = buckets.of(f32::from_bits(*k) as f64);
            }
        };
        crate::cores::join(
            || ka.keys.iter_mut().for_each(digit),
            || kb.keys.iter_mut().for_each(digit),
        );
        let perm = counting_perm(
            ka.keys.iter().chain(&kb.keys).copied(),
            buckets.bits,
            n,
            |d| d != DEGENERATE,
        );
        drop((ka, kb));
        let facets = gather_sorted(
            &perm,
            |i| crate::memory::prefetch(&tris[i as usize]),
            |i| facet_on_bed(tris[i as usize], bottom),
        );
        Surface {
            facets,
            height: span,
            degenerate,
            flat_levels: None,
        }
    }

    /// The surface of `n` triangles stored as fixed-size records, each read
    /// twice and never held in file order: first its sort key and the
    /// object's z range (4 bytes a triangle), in runs that both cores pull
    /// in turn ([`crate::cores::share`]: a second core that starts late
    /// takes fewer); then, after the counts, analysed straight into its
    /// sorted slot, a half on each core.
    /// `read(range, buf)` fills `buf` with records `range` (a run of
    /// [`RECORD_RUN`] at most, into a buffer each thread reuses) and
    /// `triangle(record)` gives a record's vertices. On 3DBenchy's binary STL
    /// that holds 7 MB less fresh memory than analysed records first.
    pub(crate) fn from_records<E: Send>(
        n: usize,
        size: usize,
        read: impl Fn(std::ops::Range<usize>, &mut [u8]) -> Result<(), E> + Sync,
        triangle: impl Fn(&[u8]) -> [DVec3; 3] + Sync,
    ) -> Result<Surface, RecordsError<E>> {
        // The keys: runs of records pulled in turn by both threads (the
        // second may start late), each run's keys into its own place.
        let mut keys = vec![0u32; n];
        let runs = std::sync::Mutex::new(keys.chunks_mut(RECORD_RUN).enumerate());
        let first_bad = std::sync::atomic::AtomicUsize::new(usize::MAX);
        type Found<E> = (ZRange, Option<(usize, RecordsError<E>)>);
        let found: std::sync::Mutex<Found<E>> = std::sync::Mutex::new((ZRange::EMPTY, None));
        // Each thread's read buffer, kept for the place pass.
        let buffers = std::sync::Mutex::new(Vec::new());
        let buffer = || vec![0u8; size * RECORD_RUN.min(n)];
        crate::cores::share(&|| {
            let mut buf = buffer();
            let mut range = ZRange::EMPTY;
            let mut error = None;
            loop {
                let next = runs.lock().unwrap_or_else(|e| e.into_inner()).next();
                let Some((c, run)) = next else { break };
                let from = c * RECORD_RUN;
                if from > first_bad.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let bytes = &mut buf[..size * run.len()];
                if let Err(e) = read(from..from + run.len(), bytes) {
                    error = Some((from, RecordsError::Read(e)));
                    break;
                }
                for (k, (rec, key)) in bytes.chunks_exact(size).zip(run.iter_mut()).enumerate() {
                    let t = triangle(rec);
                    if !t.iter().all(|v| v.is_finite()) {
                        error = Some((from + k, RecordsError::NonFinite(from + k)));
                        break;
                    }
                    *key = range.key(t);
                }
                if error.is_some() {
                    break;
                }
            }
            buffers.lock().unwrap_or_else(|e| e.into_inner()).push(buf);
            let mut f = found.lock().unwrap_or_else(|e| e.into_inner());
            f.0 = f.0.and(range);
            if let Some((at, e)) = error {
                first_bad.fetch_min(at, std::sync::atomic::Ordering::Relaxed);
                // Runs are pulled in order, so every run before a thread's
                // first bad record was read to its end by one of the two:
                // the first bad record of both is the file's first.
                if f.1.as_ref().is_none_or(|(other, _)| at < *other) {
                    f.1 = Some((at, e));
                }
            }
        });
        let (range, error) = found.into_inner().unwrap_or_else(|e| e.into_inner());
        if let Some((_, e)) = error {
            return Err(e);
        }
        let ZRange {
            bottom,
            top,
            degenerate,
        } = range;
        let span = top - bottom;
        if !bottom.is_finite() || span.is_nan() || span <= 0.0 {
            // No triangles, or a flat mesh: nothing to slice.
            return Ok(Surface {
                height: 0.0,
                degenerate,
                ..Surface::default()
            });
        }
        let cut = if n > PARALLEL { n / 2 } else { n };
        let mut buffers = buffers.into_inner().unwrap_or_else(|e| e.into_inner());
        let halves: Vec<Half<E>> = [0..cut, cut..n]
            .into_iter()
            .filter(|r| !r.is_empty())
            .map(|range| Half {
                buf: std::cell::RefCell::new(buffers.pop().unwrap_or_else(buffer)),
                range,
                failed: std::cell::RefCell::new(None),
            })
            .collect();
        let parallel = halves.len() > 1;
        let kept = n - degenerate;
        let buckets = Buckets::new(bottom, span, kept);
        let failed = std::sync::Mutex::new(None);
        let facets = counting_sort(
            halves,
            kept,
            buckets.bits,
            parallel,
            &Items {
                len: |h: &Half<E>| h.range.len(),
                // The key is z_min exactly (a record's coordinates are f32),
                // so the buckets are those of the records in memory.
                digit: |h: &Half<E>, j| {
                    let key = keys[h.range.start + j];
                    (key != DEGENERATE).then(|| buckets.of(f32::from_bits(key) as f64))
                },
                // A run that fails to read again places its facets from
                // whatever the buffer holds (every slot is written); the
                // error is returned below.
                load: |h: &Half<E>, js: std::ops::Range<usize>| {
                    let mut buf = h.buf.borrow_mut();
                    let at = h.range.start;
                    if let Err(e) = read(at + js.start..at + js.end, &mut buf[..size * js.len()]) {
                        h.failed.borrow_mut().get_or_insert(e);
                    }
                },
                facet: |h: &Half<E>, j| {
                    let k = j % RECORD_RUN;
                    facet_on_bed(triangle(&h.buf.borrow()[size * k..size * (k + 1)]), bottom)
                },
                finish: |h: Half<E>| {
                    if let Some(e) = h.failed.into_inner() {
                        failed
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .get_or_insert(e);
                    }
                },
            },
        );
        if let Some(e) = failed.into_inner().unwrap_or_else(|e| e.into_inner()) {
            return Err(RecordsError::Read(e));
        }
        Ok(Surface::sorted(facets, span, degenerate))
    }

    /// Joins runs of analysed facets, given in mesh order, into one sorted surface.
    fn from_parts(parts: Vec<Analysed>) -> Surface {
        let bottom = parts.iter().map(|p| p.bottom).fold(f64::INFINITY, f64::min);
        let top = parts
            .iter()
            .map(|p| p.top)
            .fold(f64::NEG_INFINITY, f64::max);
        if !bottom.is_finite() {
            return Surface::default();
        }
        let degenerate = parts.iter().map(|p| p.degenerate).sum();
        Surface::sorted(
            bucket_sort(parts, bottom, top - bottom),
            top - bottom,
            degenerate,
        )
    }

    /// The flat facets' levels (mid z and area) in facet order, as the
    /// sort noted them, while `facets` is still the array it made (else
    /// `None`, and [`crate::flats::find_flats`] reads every facet again:
    /// half a millisecond of `layers` on 3DBenchy).
    pub(crate) fn flat_levels(&self) -> Option<&[(f64, f64)]> {
        let of = (self.facets.as_ptr() as usize, self.facets.len());
        self.flat_levels
            .as_ref()
            .filter(|l| l.of == of)
            .map(|l| &l.levels[..])
    }

    /// A surface of sorted facets, with the flat levels noted on the way.
    fn sorted(sorted: Sorted, height: f64, degenerate: usize) -> Surface {
        let flat_levels = sorted.levels.map(|levels| FlatLevels {
            of: (sorted.facets.as_ptr() as usize, sorted.facets.len()),
            levels,
        });
        Surface {
            facets: sorted.facets,
            height,
            degenerate,
            flat_levels,
        }
    }

    /// Total surface area, mm².
    pub fn area(&self) -> f64 {
        self.facets.iter().map(|f| f.area).sum()
    }
}

/// Facets of a run of triangles in the file's z (unsorted), and that run's z range.
#[derive(Debug)]
struct Analysed {
    facets: Vec<Facet>,
    bottom: f64,
    top: f64,
    degenerate: usize,
}

impl Analysed {
    /// An empty run with room for `n` facets.
    fn with_capacity(n: usize) -> Analysed {
        Analysed {
            facets: crate::memory::with_capacity(n),
            bottom: f64::INFINITY,
            top: f64::NEG_INFINITY,
            degenerate: 0,
        }
    }

    /// Adds one triangle (see [`facet_of`]); the z range covers degenerate
    /// facets too (they still bound the object).
    #[inline(always)]
    fn push(&mut self, t: [DVec3; 3]) {
        let (f, degenerate) = facet_of(t);
        self.bottom = lo(self.bottom, f.z_min);
        self.top = hi(self.top, f.z_max);
        if degenerate {
            self.degenerate += 1;
        } else {
            self.facets.push(f);
        }
    }
}

/// Coordinates are finite (the readers reject the rest), so plain
/// comparisons stand in for the NaN-aware `f64::min`/`max`.
#[inline(always)]
fn lo(x: f64, y: f64) -> f64 {
    if y < x {
        y
    } else {
        x
    }
}

/// See [`lo`].
#[inline(always)]
fn hi(x: f64, y: f64) -> f64 {
    if y > x {
        y
    } else {
        x
    }
}

/// One triangle's facet, in the file's z: its z-span, `|n_z|` and area from
/// its vertices, and whether it has zero area (then its normal and area are
/// meaningless and it is left out).
#[inline(always)]
fn facet_of([a, b, c]: [DVec3; 3]) -> (Facet, bool) {
    let z_min = lo(lo(a.z, b.z), c.z);
    let z_max = hi(hi(a.z, b.z), c.z);
    let (u, v) = (b - a, c - a);
    let n = u.cross(v);
    let len2 = n.length_squared();
    let len = len2.sqrt();
    // Relative threshold: a sliver far from the origin still has a
    // meaningful normal as long as its cross product is not rounding noise.
    let scale = hi(u.length_squared(), v.length_squared());
    let degenerate = len.is_nan() || len <= 1e-12 * scale || len == 0.0;
    let f = Facet {
        z_min,
        z_max,
        n_z: (n.z / len).abs(),
        area: 0.5 * len,
    };
    (f, degenerate)
}

/// The z range of a run of triangles (degenerate ones too: they still
/// bound the object) and how many have zero area.
#[derive(Clone, Copy, Debug)]
struct ZRange {
    bottom: f64,
    top: f64,
    degenerate: usize,
}

impl ZRange {
    /// No triangles yet.
    const EMPTY: ZRange = ZRange {
        bottom: f64::INFINITY,
        top: f64::NEG_INFINITY,
        degenerate: 0,
    };

    /// One triangle's sort key (its `z_min` as f32 bits, [`DEGENERATE`] for
    /// a zero-area one), its z span taken into the range.
    #[inline(always)]
    fn key(&mut self, t: [DVec3; 3]) -> u32 {
        let (f, degenerate) = facet_of(t);
        self.bottom = lo(self.bottom, f.z_min);
        self.top = hi(self.top, f.z_max);
        if degenerate {
            self.degenerate += 1;
            DEGENERATE
        } else {
            (f.z_min as f32).to_bits()
        }
    }

    /// The range of both runs.
    fn and(self, o: ZRange) -> ZRange {
        ZRange {
            bottom: lo(self.bottom, o.bottom),
            top: hi(self.top, o.top),
            degenerate: self.degenerate + o.degenerate,
        }
    }
}

/// The sort keys of a run of triangles (see [`ZRange::key`]) and its range.
struct SortKeys {
    keys: Vec<u32>,
    range: ZRange,
}

/// The key of a zero-area triangle (a NaN's bits: no finite z has them).
const DEGENERATE: u32 = u32::MAX;

fn sort_keys(tris: &[[DVec3; 3]]) -> SortKeys {
    let mut range = ZRange::EMPTY;
    let keys = tris.iter().map(|&t| range.key(t)).collect();
    SortKeys { keys, range }
}

/// One pass over a run of triangles (see [`Analysed::push`]).
fn analyse(tris: &[[DVec3; 3]]) -> Analysed {
    let mut out = Analysed::with_capacity(tris.len());
    for &t in tris {
        out.push(t);
    }
    out
}

/// Shifts facets so z = 0 is the mesh's lowest vertex (whatever the file's
/// origin) and sorts them stably by [`order`]: a counting sort on the top
/// bits of `z_min` quantised to 32 bits over the object's height (monotone in
/// `z_min`), then an insertion pass that puts the few facets sharing a
/// bucket with a different `z_min` in exact order. Measured on 3DBenchy: 3× faster than a bucket sort with comparison
/// sorts inside the buckets, 10× faster than a comparison sort.
///
/// Each part (a run of the mesh, in mesh order) is counted and then placed
/// by a core of its own: within a bucket the parts take their slots in
/// mesh order, so the result is that of one pass. Placing the records
/// straight into their slots, where a permutation used to be built on one
/// core and gathered through, took Benchy's sort from 4.5 to 2.5 ms
/// (timed inside `layers`).
fn bucket_sort(parts: Vec<Analysed>, bottom: f64, span: f64) -> Sorted {
    let shifted = |f: &Facet| Facet {
        z_min: f.z_min - bottom,
        z_max: f.z_max - bottom,
        ..*f
    };
    let n: usize = parts.iter().map(|p| p.facets.len()).sum();
    if n < 64 || span.is_nan() || span <= 0.0 {
        let mut f: Vec<Facet> = parts.iter().flat_map(|p| &p.facets).map(shifted).collect();
        f.sort_by(order);
        return Sorted {
            facets: f,
            levels: None,
        };
    }
    // One counting pass on the key's top bits, about one bucket per two to
    // four facets; inside a bucket (a band of z under a micron on a 50 mm
    // part) facets stay in mesh order and the insertion pass below orders
    // the distinct ones.
    let buckets = Buckets::new(bottom, span, n);
    let parallel = n > PARALLEL && parts.len() > 1;
    counting_sort(
        parts,
        n,
        buckets.bits,
        parallel,
        &Items {
            len: |p: &Analysed| p.facets.len(),
            digit: |p: &Analysed, j: usize| Some(buckets.of(p.facets[j].z_min)),
            load: |_: &Analysed, _| {},
            facet: |p: &Analysed, j| shifted(&p.facets[j]),
            finish: drop,
        },
    )
}

/// How [`counting_sort`] sees the items of one part: how many, the bucket
/// of item `j` (`None`: it takes no slot), a call before the place pass
/// takes items `[from, to)` (a run of at most [`RECORD_RUN`], starting at a
/// multiple of it), the facet of item `j`, and what becomes of the part
/// once placed.
struct Items<L, D, G, F, H> {
    len: L,
    digit: D,
    load: G,
    facet: F,
    finish: H,
}

/// A stable counting sort of facets from parts given in mesh order, each
/// counted and then placed by a core of its own (when `parallel`): within
/// a bucket the parts take their slots in mesh order, so the result is that
/// of one pass. The counts and the places come from the same `digit` of
/// the same items, so every slot of the result is written once. Then the
/// insertion pass ([`finish_sort`]), split at a bucket start.
fn counting_sort<P: Send, L, D, G, F, H>(
    parts: Vec<P>,
    n: usize,
    bits: u32,
    parallel: bool,
    items: &Items<L, D, G, F, H>,
) -> Sorted
where
    L: Fn(&P) -> usize + Sync,
    D: Fn(&P, usize) -> Option<u32> + Sync,
    G: Fn(&P, std::ops::Range<usize>) + Sync,
    F: Fn(&P, usize) -> Facet + Sync,
    H: Fn(P) + Sync,
{
    let mut out: Vec<Facet> = crate::memory::with_capacity_in_huge_pages(n);
    let mut counted = crate::cores::each(parts, parallel, &|p: P| {
        let mut count = vec![0u32; 1 << bits];
        for j in 0..(items.len)(&p) {
            if let Some(d) = (items.digit)(&p, j) {
                count[d as usize] += 1;
            }
        }
        (p, count)
    });
    // Each part's first slot in each bucket: the buckets in order, and
    // within one the parts in mesh order. `mid` is the first bucket start
    // at or after the middle, where the insertion pass splits.
    let (mut sum, mut mid) = (0usize, n);
    for d in 0..1usize << bits {
        if mid == n && sum >= n / 2 {
            mid = sum;
        }
        for (_, count) in counted.iter_mut() {
            let here = count[d];
            count[d] = sum as u32;
            sum += here as usize;
        }
    }
    assert_eq!(sum, n, "the parts hold the items counted");
    let slots = Slots(out.spare_capacity_mut()[..n].as_mut_ptr());
    let slots = &slots;
    crate::cores::each(counted, parallel, &|(p, mut next): (P, Vec<u32>)| {
        let len = (items.len)(&p);
        for from in (0..len).step_by(RECORD_RUN) {
            let to = (from + RECORD_RUN).min(len);
            (items.load)(&p, from..to);
            for j in from..to {
                if let Some(d) = (items.digit)(&p, j) {
                    let slot = &mut next[d as usize];
                    assert!((*slot as usize) < n);
                    // SAFETY: in bounds (checked above). `next[d]` runs over
                    // this part's share of bucket d, which the count above
                    // sized to the part's items of digit d; the shares of all
                    // parts and buckets are disjoint and cover 0..n, so each
                    // slot is written once, by one thread.
                    unsafe {
                        slots
                            .0
                            .add(*slot as usize)
                            .write(std::mem::MaybeUninit::new((items.facet)(&p, j)))
                    };
                    *slot += 1;
                }
            }
        }
        // The part's memory goes back on the core that used it.
        drop(next);
        (items.finish)(p);
    });
    // SAFETY: both passes have returned, so every one of the first `n`
    // slots was written (see above).
    unsafe { out.set_len(n) };
    // No facet is ever out of order with one of another bucket (the digit
    // is monotone in z_min), so the insertion pass splits at a bucket start.
    // The insertion pass is the last to read every facet: it notes the flat
    // facets' levels in their final order (`Surface::flat_levels`).
    let (lo, hi) = out.split_at_mut(mid);
    let finish = |part: &mut [Facet]| -> Vec<(f64, f64)> {
        let mut levels = Vec::new();
        finish_sort(part, Some(&mut levels));
        levels.into_iter().map(|(z, a, _)| (z, a)).collect()
    };
    let (mut levels, high) = if parallel {
        crate::cores::join(|| finish(lo), || finish(hi))
    } else {
        (finish(lo), finish(hi))
    };
    levels.extend(high);
    Sorted {
        facets: out,
        levels: Some(levels),
    }
}

/// Sorted facets, and the flat levels noted on the way (see
/// [`Surface::flat_levels`]).
struct Sorted {
    facets: Vec<Facet>,
    levels: Option<Vec<(f64, f64)>>,
}

/// Records read at a time by [`Surface::from_records`] (250 kB of binary
/// STL, which stays in cache), and the runs [`counting_sort`] places.
const RECORD_RUN: usize = 5000;

/// One half of [`Surface::from_records`]' triangles: the buffer their
/// records are read into again, and the first read that failed.
struct Half<E> {
    range: std::ops::Range<usize>,
    buf: std::cell::RefCell<Vec<u8>>,
    failed: std::cell::RefCell<Option<E>>,
}

/// Why [`Surface::from_records`] made no surface.
#[derive(Debug)]
pub(crate) enum RecordsError<E> {
    /// A read failed.
    Read(E),
    /// A vertex of this triangle (0-based) is NaN or infinite, the first
    /// such in record order.
    NonFinite(usize),
}

/// The sorted array's slots, written by the placing threads at disjoint
/// places (see [`counting_sort`]).
struct Slots(*mut std::mem::MaybeUninit<Facet>);

// SAFETY: the threads that share `Slots` write disjoint slots and read none;
// the owner reads them only after every writer has returned.
unsafe impl Sync for Slots {}

/// The counting sort's buckets over `[bottom, bottom + span]`: the top
/// `bits` bits of z quantised to 32 bits over the span, monotone in z. One
/// formula for every path, so a key's bucket is its record's (an STL's
/// f32 z_min is its f64 z_min exactly).
struct Buckets {
    bottom: f64,
    scale: f64,
    bits: u32,
}

impl Buckets {
    /// Buckets for `n` facets (see [`bucket_bits`]).
    fn new(bottom: f64, span: f64, n: usize) -> Buckets {
        Buckets {
            bottom,
            scale: (u32::MAX as f64) / span,
            bits: bucket_bits(n),
        }
    }

    /// The bucket of a facet whose lowest z is `z`.
    #[inline(always)]
    fn of(&self, z: f64) -> u32 {
        (((z - self.bottom) * self.scale) as u32) >> (32 - self.bits)
    }
}

/// A triangle's facet, dropped to the bed (z − `bottom`).
#[inline(always)]
fn facet_on_bed(t: [DVec3; 3], bottom: f64) -> Facet {
    let mut f = facet_of(t).0;
    f.z_min -= bottom;
    f.z_max -= bottom;
    f
}

/// Bits of the bucket index: about one bucket per two to four facets, at
/// most 2²² (16 MB of counters). On 10M facets 2²⁴ buckets made the
/// counting pass write 64 MB of counters at random: the 2²² cap took the
/// stack from 388 to 366 ms (median, same run; scrambled facet order 722 to
/// 684 ms), the few more facets sharing a bucket costing less than the
/// counters saved. The same held on 3DBenchy (225k facets): 2¹⁶ buckets
/// instead of 2¹⁸ (256 kB of counters instead of 1 MB, fresh pages that
/// fit the second-level cache) took the counting pass from 2.24 to 1.53 ms
/// and all of the sort from 6.4 to 5.0 ms (medians of 40 runs, timed
/// inside `layers`), [`finish_sort`] ordering the facets that now share a
/// bucket.
fn bucket_bits(n: usize) -> u32 {
    (usize::BITS - n.leading_zeros())
        .saturating_sub(2)
        .clamp(8, 22)
}

/// The stable counting sort of `n` kept items by their bucket `digits`
/// (items that `keep` refuses take no slot): `perm[k]` is the index, among
/// all digits, of the item at sorted position `k`.
fn counting_perm(
    digits: impl Iterator<Item = u32> + Clone,
    bits: u32,
    n: usize,
    keep: impl Fn(u32) -> bool,
) -> Vec<u32> {
    let mut count = vec![0u32; 1 << bits];
    for d in digits.clone().filter(|&d| keep(d)) {
        count[d as usize] += 1;
    }
    let mut sum = 0;
    for c in count.iter_mut() {
        let here = *c;
        *c = sum;
        sum += here;
    }
    let mut perm = vec![0u32; n];
    for (i, d) in digits.enumerate() {
        if keep(d) {
            let slot = &mut count[d as usize];
            perm[*slot as usize] = i as u32;
            *slot += 1;
        }
    }
    perm
}

/// The facets `at(perm[k])` for every k, in that order: above [`PARALLEL`]
/// facets two threads each write their half straight into the result's
/// memory and note whether it came out in `z_min` order. Where it did not,
/// [`finish_sort`] puts the facets that share a bucket with a different
/// `z_min` in exact, stable order.
fn gather_sorted(
    perm: &[u32],
    ahead: impl Fn(u32) + Sync,
    at: impl Fn(u32) -> Facet + Sync,
) -> Vec<Facet> {
    let n = perm.len();
    // Writes `dst[k] = at(idx[k])`; true when the run is in order.
    let fill = |dst: &mut [std::mem::MaybeUninit<Facet>], idx: &[u32]| {
        let mut last = f64::NEG_INFINITY;
        let mut sorted = true;
        for (k, (d, &i)) in dst.iter_mut().zip(idx).enumerate() {
            if let Some(&next) = idx.get(k + GATHER_AHEAD) {
                ahead(next);
            }
            let f = at(i);
            sorted &= last <= f.z_min;
            last = f.z_min;
            d.write(f);
        }
        sorted
    };
    let mut out: Vec<Facet> = crate::memory::with_capacity(n);
    let spare = &mut out.spare_capacity_mut()[..n];
    let sorted = if n > PARALLEL {
        let (lo, hi) = spare.split_at_mut(n / 2);
        let (plo, phi) = perm.split_at(n / 2);
        let (a, b) = crate::cores::join(|| fill(lo, plo), || fill(hi, phi));
        a & b
    } else {
        fill(spare, perm)
    };
    // SAFETY: both `fill` calls above returned, so every one of the first
    // `n` slots was written (`dst` and `idx` have the same length in each
    // half, and the halves cover 0..n). Writing into the spare capacity
    // and then setting the length lets each thread fault in its own half
    // of the pages. The safe ways cost a serial pass over all of them: on
    // 10M facets a zero-filled vector written first made the stack 401 ms
    // instead of 371 (medians of the same run, the surface 345 instead of
    // 275), and two vectors joined by a copy 524 ms.
    unsafe { out.set_len(n) };
    // Only the two-thread path has a junction (n > PARALLEL, so n / 2 ≥ 1).
    let junction = n <= PARALLEL || out[n / 2 - 1].z_min <= out[n / 2].z_min;
    if !(sorted && junction) {
        finish_sort(&mut out, None);
    }
    out
}

/// How many items ahead [`gather_sorted`] asks for the memory it will read.
const GATHER_AHEAD: usize = 16;

/// Puts the facets that share a bucket with a different `z_min` in exact,
/// stable order: an insertion pass, since the buckets leave few of them,
/// which hands over to a merge sort when a crowded bucket would make it
/// quadratic (thousands of facets a few picometres apart in scrambled
/// order). Both only move a facet past a strictly larger `z_min`, so ties
/// keep mesh order either way.
///
/// With `levels`, also the flat facets' levels (mid z, area and place) in
/// the final order: each facet's level goes in where the facet lands, the
/// levels it passes moving up a place with it (few: facets move only within
/// a bucket).
fn finish_sort(out: &mut [Facet], mut levels: Option<&mut Vec<(f64, f64, usize)>>) {
    let mut budget = 8 * out.len();
    for i in 0..out.len() {
        let mut j = i;
        while j > 0 && out[j - 1].z_min > out[j].z_min {
            if budget == 0 {
                out.sort_by(order);
                if let Some(l) = levels {
                    *l = out
                        .iter()
                        .enumerate()
                        .filter_map(|(k, f)| crate::flats::level(f).map(|(z, a)| (z, a, k)))
                        .collect();
                }
                return;
            }
            budget -= 1;
            out.swap(j - 1, j);
            j -= 1;
        }
        if let Some(l) = levels.as_deref_mut() {
            let flat = crate::flats::level(&out[j]);
            if j < i || flat.is_some() {
                // Levels at places j..i moved up one; this one goes before them.
                let mut at = l.len();
                while at > 0 && l[at - 1].2 >= j {
                    l[at - 1].2 += 1;
                    at -= 1;
                }
                if let Some((z, a)) = flat {
                    l.insert(at, (z, a, j));
                }
            }
        }
    }
}

/// Facet count above which [`Surface::new`] sorts by keys before analysing
/// into the sorted slots. Below it the records fit in cache, and the
/// second cross product costs more than the memory saves (3DBenchy's 225k
/// facets in `apply`: 120 ms CPU by keys, 117 ms by records).
const KEYS_FIRST: usize = 1_000_000;

/// Facet count above which the sort uses a second thread.
const PARALLEL: usize = 100_000;

/// The order facets are sorted in: by `z_min`, ties in mesh order (the sort
/// is stable), so the result is the same however the analysis was split.
fn order(p: &Facet, q: &Facet) -> std::cmp::Ordering {
    p.z_min.total_cmp(&q.z_min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_from_vertices_not_stored() {
        // A 45° facet: |n_z| = sin 45°.
        let m = Mesh {
            triangles: vec![
                [
                    DVec3::new(0.0, 0.0, 0.0),
                    DVec3::new(1.0, 0.0, 0.0),
                    DVec3::new(0.0, 1.0, 1.0),
                ],
                // zero-area sliver (collinear)
                [
                    DVec3::new(0.0, 0.0, 0.0),
                    DVec3::new(1.0, 1.0, 1.0),
                    DVec3::new(2.0, 2.0, 2.0),
                ],
            ],
        };
        let s = Surface::new(&m);
        assert_eq!(s.facets.len(), 1);
        assert_eq!(s.degenerate, 1);
        assert!((s.facets[0].n_z - 0.5f64.sqrt()).abs() < 1e-15);
        assert!((s.facets[0].area - 0.5 * 2f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.height, 2.0);
    }

    #[test]
    fn sorting_by_keys_equals_sorting_the_records() {
        // Lifted off the bed, in a scrambled order and with zero-area
        // facets: the key path gives what one pass and the
        // bucket sort of the records give.
        let mut mesh = crate::shapes::sphere(5.0, 200, 300);
        let n = mesh.triangles.len();
        let mut tris: Vec<[DVec3; 3]> = (0..n).map(|i| mesh.triangles[(i * 7919) % n]).collect();
        for (i, t) in tris.iter_mut().enumerate() {
            for v in t.iter_mut() {
                v.z += 3.7;
            }
            if i % 1000 == 0 {
                t[2] = t[1];
            }
        }
        mesh.triangles = tris;
        let s = Surface::by_keys(&mesh.triangles);
        let records = Surface::from_parts(vec![analyse(&mesh.triangles)]);
        assert!(s.degenerate >= n / 1000);
        assert_eq!(s.degenerate, records.degenerate);
        assert_eq!(s.height, records.height);
        assert_eq!(s.facets, records.facets);
    }

    /// A scrambled soup with many equal and nearly equal `z_min` (one
    /// bucket holding facets a picometre apart) and zero-area facets: both
    /// sort paths give the stable sort by `z_min`, and so do halves that
    /// come out of order only where they meet.
    #[test]
    fn radix_and_bucket_sorts_equal_a_stable_sort() {
        let tris = soup(150_000, 1e-12, |x| x);
        let one = analyse(&tris);
        let mut want: Vec<Facet> = one
            .facets
            .iter()
            .map(|f| Facet {
                z_min: f.z_min - one.bottom,
                z_max: f.z_max - one.bottom,
                ..*f
            })
            .collect();
        want.sort_by(order);
        let keys = Surface::by_keys(&tris);
        let records = Surface::from_parts(vec![analyse(&tris)]);
        assert!(one.degenerate > 100);
        assert_eq!(keys.degenerate, one.degenerate);
        assert_eq!(keys.facets, want);
        assert_eq!(records.facets, want);
        // Each half sorted, the whole not: only the junction check sees it.
        let perm: Vec<u32> = (0..want.len() as u32).collect();
        let half = want.len() / 2;
        let mut swapped = want.clone();
        swapped.swap(half - 1, half);
        assert!(swapped[half - 1].z_min > swapped[half].z_min);
        assert_eq!(gather_sorted(&perm, |_| {}, |i| swapped[i as usize]), want);
    }

    /// A scrambled soup of `n` triangles: a quarter on a 0.25 mm grid of
    /// z, a quarter within eight `tie` steps of z = 3 (one crowded
    /// bucket), one in 997 of zero area; each coordinate passed through
    /// `round`.
    fn soup(n: usize, tie: f64, round: impl Fn(f64) -> f64) -> Vec<[DVec3; 3]> {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as f64 / (1u64 << 31) as f64
        };
        let v = |x: f64, y: f64, z: f64| DVec3::new(round(x), round(y), round(z));
        (0..n)
            .map(|i| {
                let z = match i % 4 {
                    0 => (next() * 40.0).floor() * 0.25,
                    1 => 3.0 + tie * (next() * 8.0).floor(),
                    _ => next() * 30.0 - 5.0,
                };
                let (x, y) = (next() * 10.0, next() * 10.0);
                let a = v(x, y, z);
                let b = v(x + 1.0, y, z + next());
                let c = if i % 997 == 0 {
                    a
                } else {
                    v(x, y + 1.0, z + next())
                };
                [a, b, c]
            })
            .collect()
    }

    /// f32 triangles (as in a binary STL) as 36-byte records, read back
    /// through [`Surface::from_records`] by [`triangle`].
    fn f32_soup(n: usize) -> Vec<[DVec3; 3]> {
        soup(n, 1e-6, |x| x as f32 as f64)
    }

    fn records(tris: &[[DVec3; 3]]) -> Vec<u8> {
        tris.iter()
            .flat_map(|t| t.iter().flat_map(|v| v.to_array()))
            .flat_map(|c| (c as f32).to_le_bytes())
            .collect()
    }

    fn triangle(rec: &[u8]) -> [DVec3; 3] {
        let c = |k: usize| f32::from_le_bytes(rec[4 * k..4 * k + 4].try_into().unwrap()) as f64;
        [0, 1, 2].map(|v| DVec3::new(c(3 * v), c(3 * v + 1), c(3 * v + 2)))
    }

    #[test]
    fn records_read_twice_equal_the_sorted_mesh() {
        for n in [1000, 150_000] {
            let tris = f32_soup(n);
            let bytes = records(&tris);
            let read = |r: std::ops::Range<usize>, buf: &mut [u8]| -> Result<(), ()> {
                buf.copy_from_slice(&bytes[36 * r.start..36 * r.end]);
                Ok(())
            };
            let got = Surface::from_records(n, 36, read, triangle).unwrap();
            let mesh = Mesh {
                triangles: tris.clone(),
            };
            let want = Surface::new(&mesh);
            assert!(got.degenerate > 0);
            assert_eq!(got.facets, want.facets, "{n}");
            assert_eq!((got.height, got.degenerate), (want.height, want.degenerate));
            // The same with the records sorted in one part.
            let one = Surface::from_parts(vec![analyse(&tris)]);
            assert_eq!(got.facets, one.facets, "{n}");
        }
    }

    #[test]
    fn records_report_the_first_bad_triangle_and_a_failed_read() {
        let n = 150_000;
        let mut tris = f32_soup(n);
        for k in [n - 10, n * 3 / 4] {
            tris[k][1].y = f64::NAN;
        }
        let bytes = records(&tris);
        let read = |r: std::ops::Range<usize>, buf: &mut [u8]| -> Result<(), ()> {
            buf.copy_from_slice(&bytes[36 * r.start..36 * r.end]);
            Ok(())
        };
        match Surface::from_records(n, 36, read, triangle) {
            Err(RecordsError::NonFinite(k)) => assert_eq!(k, n * 3 / 4),
            other => panic!("{other:?}"),
        }
        // A read that fails only in the second pass: the error, not a surface.
        let good = records(&f32_soup(n));
        let runs = n.div_ceil(RECORD_RUN);
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let read = |r: std::ops::Range<usize>, buf: &mut [u8]| -> Result<(), &str> {
            buf.copy_from_slice(&good[36 * r.start..36 * r.end]);
            let c = calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            if c == runs + 3 {
                Err("gone")
            } else {
                Ok(())
            }
        };
        match Surface::from_records(n, 36, read, triangle) {
            Err(RecordsError::Read(e)) => assert_eq!(e, "gone"),
            other => panic!("{other:?}"),
        }
    }

    /// Flat facets a picometre apart in one bucket, in scrambled order, so
    /// the insertion pass moves them: the levels the sort notes are the
    /// levels of the sorted facets, in their order, on every path.
    #[test]
    fn noted_flat_levels_are_those_of_the_sorted_facets() {
        let mut tris = soup(150_000, 1e-12, |x| x);
        let mut seed = 7u64;
        for (i, t) in tris.iter_mut().enumerate().filter(|(i, _)| i % 3 == 0) {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let z = 3.0 + 1e-12 * ((seed >> 40) % 8) as f64 + if i % 2 == 0 { 0.0 } else { 1.5 };
            for v in t.iter_mut() {
                v.z = z;
            }
        }
        let mesh = Mesh { triangles: tris };
        for s in [
            Surface::new(&mesh),
            Surface::from_parts(vec![analyse(&mesh.triangles)]),
        ] {
            let want: Vec<(f64, f64)> = s.facets.iter().filter_map(crate::flats::level).collect();
            assert!(want.len() > 40_000);
            let bits = |l: &[(f64, f64)]| -> Vec<(u64, u64)> {
                l.iter().map(|(z, a)| (z.to_bits(), a.to_bits())).collect()
            };
            assert_eq!(bits(s.flat_levels().unwrap()), bits(&want));
            // A copy has other memory: its levels are read again, the same.
            let copy = s.clone();
            assert!(copy.flat_levels().is_none());
            assert_eq!(
                crate::flats::find_flats(&copy),
                crate::flats::find_flats(&s)
            );
        }
    }

    #[test]
    fn two_thread_split_equals_one_pass() {
        let mesh = crate::shapes::sphere(5.0, 200, 300);
        assert!(mesh.len() > 100_000);
        let s = Surface::new(&mesh);
        let one = analyse(&mesh.triangles);
        let mut sorted = one.facets.clone();
        sorted.sort_by(order);
        assert_eq!(s.facets, sorted);
        assert_eq!(s.degenerate, one.degenerate);
    }
}
