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
        let (bottom, top) = (ka.bottom.min(kb.bottom), ka.top.max(kb.top));
        let degenerate = ka.degenerate + kb.degenerate;
        if !bottom.is_finite() {
            return Surface::default();
        }
        let span = top - bottom;
        let n = tris.len() - degenerate;
        if span.is_nan() || span <= 0.0 {
            // A flat mesh: every key is the same bucket.
            return Surface::from_parts(vec![analyse(tris)]);
        }
        let bits = bucket_bits(n);
        let scale = (u32::MAX as f64) / span;
        // f32 rounding is monotone, so the buckets of the f32 keys are in
        // z_min order up to neighbouring buckets, which `finish_sort` puts
        // in exact order like any other tie.
        let digit = |k: &mut u32| {
            if *k != DEGENERATE {
                *k = (((f32::from_bits(*k) as f64 - bottom) * scale) as u32) >> (32 - bits);
            }
        };
        crate::cores::join(
            || ka.keys.iter_mut().for_each(digit),
            || kb.keys.iter_mut().for_each(digit),
        );
        let perm = counting_perm(ka.keys.iter().chain(&kb.keys).copied(), bits, n, |d| {
            d != DEGENERATE
        });
        drop((ka, kb));
        let facets = gather_sorted(
            &perm,
            |i| crate::memory::prefetch(&tris[i as usize]),
            |i| {
                let mut f = facet_of(tris[i as usize]).0;
                f.z_min -= bottom;
                f.z_max -= bottom;
                f
            },
        );
        Surface {
            facets,
            height: span,
            degenerate,
        }
    }

    /// Joins runs of analysed facets, given in mesh order, into one sorted surface.
    pub(crate) fn from_parts(parts: Vec<Analysed>) -> Surface {
        let bottom = parts.iter().map(|p| p.bottom).fold(f64::INFINITY, f64::min);
        let top = parts
            .iter()
            .map(|p| p.top)
            .fold(f64::NEG_INFINITY, f64::max);
        if !bottom.is_finite() {
            return Surface::default();
        }
        let degenerate = parts.iter().map(|p| p.degenerate).sum();
        Surface {
            facets: bucket_sort(parts, bottom, top - bottom),
            height: top - bottom,
            degenerate,
        }
    }

    /// Total surface area, mm².
    pub fn area(&self) -> f64 {
        self.facets.iter().map(|f| f.area).sum()
    }
}

/// Facets of a run of triangles in the file's z (unsorted), and that run's z range.
#[derive(Debug)]
pub(crate) struct Analysed {
    pub(crate) facets: Vec<Facet>,
    pub(crate) bottom: f64,
    pub(crate) top: f64,
    pub(crate) degenerate: usize,
}

impl Analysed {
    /// An empty run with room for `n` facets.
    pub(crate) fn with_capacity(n: usize) -> Analysed {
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
    pub(crate) fn push(&mut self, t: [DVec3; 3]) {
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

/// The sort key of each triangle (its `z_min` as f32 bits, [`DEGENERATE`]
/// for a zero-area one) and the z range of a run of triangles.
struct SortKeys {
    keys: Vec<u32>,
    bottom: f64,
    top: f64,
    degenerate: usize,
}

/// The key of a zero-area triangle (a NaN's bits: no finite z has them).
const DEGENERATE: u32 = u32::MAX;

fn sort_keys(tris: &[[DVec3; 3]]) -> SortKeys {
    let mut out = SortKeys {
        keys: Vec::with_capacity(tris.len()),
        bottom: f64::INFINITY,
        top: f64::NEG_INFINITY,
        degenerate: 0,
    };
    out.keys.extend(tris.iter().map(|&t| {
        let (f, degenerate) = facet_of(t);
        out.bottom = lo(out.bottom, f.z_min);
        out.top = hi(out.top, f.z_max);
        if degenerate {
            out.degenerate += 1;
            DEGENERATE
        } else {
            (f.z_min as f32).to_bits()
        }
    }));
    out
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
/// sorts inside the buckets, 10× faster than a comparison sort. Above
/// [`PARALLEL`] facets the bucket digits and the gather run on two threads
/// (each writes its own half, so the result is the same).
fn bucket_sort(parts: Vec<Analysed>, bottom: f64, span: f64) -> Vec<Facet> {
    let shifted = |f: &Facet| Facet {
        z_min: f.z_min - bottom,
        z_max: f.z_max - bottom,
        ..*f
    };
    let n: usize = parts.iter().map(|p| p.facets.len()).sum();
    if n < 64 || span.is_nan() || span <= 0.0 {
        let mut f: Vec<Facet> = parts.iter().flat_map(|p| &p.facets).map(shifted).collect();
        f.sort_by(order);
        return f;
    }
    let lists: Vec<&[Facet]> = parts.iter().map(|p| p.facets.as_slice()).collect();
    let scale = (u32::MAX as f64) / span;
    // One counting pass on the key's top bits, about one bucket per two to
    // four facets; inside a bucket (a band of z under a micron on a 50 mm
    // part) facets stay in mesh order and the insertion pass below orders
    // the distinct ones.
    let bits = bucket_bits(n);
    let digit = |f: &Facet| (((f.z_min - bottom) * scale) as u32) >> (32 - bits);
    let digits: Vec<u32> = if n > PARALLEL {
        let (first, rest) = lists.split_at(1);
        let (mut d, tail) = crate::cores::join(
            || first[0].iter().map(digit).collect::<Vec<u32>>(),
            || {
                rest.iter()
                    .flat_map(|l| l.iter())
                    .map(digit)
                    .collect::<Vec<u32>>()
            },
        );
        d.extend_from_slice(&tail);
        d
    } else {
        lists.iter().flat_map(|l| l.iter()).map(digit).collect()
    };
    let perm = counting_perm(digits.iter().copied(), bits, n, |_| true);
    drop(digits);
    // Indices run over the lists back to back.
    let mut offsets = Vec::with_capacity(lists.len());
    let mut o = 0;
    for l in &lists {
        offsets.push(o);
        o += l.len();
    }
    let at = |i: usize| {
        let mut li = offsets.len() - 1;
        while offsets[li] > i {
            li -= 1;
        }
        &lists[li][i - offsets[li]]
    };
    let out = gather_sorted(
        &perm,
        |i| crate::memory::prefetch(at(i as usize)),
        |i| shifted(at(i as usize)),
    );
    drop(parts);
    out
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
        finish_sort(&mut out);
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
fn finish_sort(out: &mut [Facet]) {
    let mut budget = 8 * out.len();
    for i in 1..out.len() {
        let mut j = i;
        while j > 0 && out[j - 1].z_min > out[j].z_min {
            if budget == 0 {
                out.sort_by(order);
                return;
            }
            budget -= 1;
            out.swap(j - 1, j);
            j -= 1;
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
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as f64 / (1u64 << 31) as f64
        };
        let tris: Vec<[DVec3; 3]> = (0..150_000)
            .map(|i| {
                let z = match i % 4 {
                    0 => (next() * 40.0).floor() * 0.25,
                    1 => 3.0 + 1e-12 * (next() * 8.0).floor(),
                    _ => next() * 30.0 - 5.0,
                };
                let (x, y) = (next() * 10.0, next() * 10.0);
                let a = DVec3::new(x, y, z);
                let b = DVec3::new(x + 1.0, y, z + next());
                let c = if i % 997 == 0 {
                    a
                } else {
                    DVec3::new(x, y + 1.0, z + next())
                };
                [a, b, c]
            })
            .collect();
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
