//! Both passes on several cores, with output byte for byte that of the
//! sequential passes (which stay the reference: one thread runs them).
//!
//! The file is cut into chunks of whole lines, the same way in both passes.
//!
//! - Pass one: each chunk is scanned on its own ([`scan`]) for the lines only
//!   a settled analyser's fast path would see; an ordered merge feeds the
//!   analyser the rest and records a [`Checkpoint`] at every chunk start.
//! - Pass two: each chunk is rewritten from its checkpoint. The one thing a
//!   checkpoint lacks is the E position (a float accumulated over the whole
//!   file), so a chunk records its E changes for the merge to replay and is
//!   redone there, after its predecessor, only if its output needed the
//!   position (absolute E before the chunk's first `G92 E`).
//!
//! Results go to the merge through a bounded queue in chunk order, so memory
//! is a fixed number of chunks, whatever the file size.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Mutex;

use super::layers::{scan, Analyzer, Checkpoint, Piece};
use super::lexer::{line_end, split_ending};
use super::machine::EModeRule;
use super::regrade::{EEvent, ERunning, Phase, Plan, RegradeCounts, Rewriter, Speculation};
use super::{rewrite_block, GcodeError, MAX_LINE};

/// How a regrade spreads its work. The output never depends on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Parallelism {
    /// Worker threads; 1 runs the sequential passes.
    pub threads: usize,
    /// Target chunk size in bytes (chunks end at a line end).
    pub chunk_bytes: usize,
}

/// Results queued per worker: enough to keep the workers busy while the
/// merge catches up, few enough to keep memory flat. At most
/// `IN_FLIGHT × threads + 2` chunks are alive at once (queued, plus the one
/// the merge holds and the one the reader holds), each with its input (a
/// chunk and at most one line more) and its output (a few per cent larger:
/// rewritten numbers are longer).
const IN_FLIGHT: usize = 2;

impl Parallelism {
    /// The default chunk: large enough that the per-chunk costs (a queue
    /// hop, a checkpoint) vanish, small enough that the buffers in flight
    /// stay in cache and cost few page faults (measured on a 52 MB file:
    /// 2.0 k faults at 256 kB, 5.3 k at 1 MB, 19.5 k at 4 MB).
    pub const CHUNK: usize = 256 << 10;

    /// One thread per available core (`std::thread::available_parallelism`),
    /// or `VARILAYER_THREADS` when it is set to a positive number.
    pub fn available() -> Self {
        let threads = std::env::var("VARILAYER_THREADS")
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok())
            .filter(|&n| n > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        Parallelism {
            threads,
            chunk_bytes: Self::CHUNK,
        }
    }

    /// The sequential passes.
    // Public API, unused inside the crate until the root re-exports it.
    #[allow(dead_code)]
    pub fn sequential() -> Self {
        Parallelism {
            threads: 1,
            chunk_bytes: Self::CHUNK,
        }
    }
}

/// Buffers handed back by the merge for the next chunks: fresh megabyte
/// buffers cost a page fault per 4 kB, which was a fifth of the CPU time.
struct Pool<T>(Mutex<Vec<Vec<T>>>);

impl<T> Pool<T> {
    fn new() -> Self {
        Pool(Mutex::new(Vec::new()))
    }

    /// An empty buffer with room for `cap` items.
    fn take(&self, cap: usize) -> Vec<T> {
        let mut v = self
            .0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .pop()
            .unwrap_or_default();
        v.reserve(cap);
        v
    }

    fn give(&self, mut v: Vec<T>) {
        v.clear();
        let mut pool = self.0.lock().unwrap_or_else(|p| p.into_inner());
        // More than the chunks in flight are never needed at once.
        if pool.len() < 64 {
            pool.push(v);
        }
    }
}

/// The buffers both passes reuse.
pub(crate) struct Pools {
    bytes: Pool<u8>,
    outs: Pool<u8>,
    pieces: Pool<Piece>,
    events: Pool<EEvent>,
}

impl Pools {
    pub fn new() -> Self {
        Pools {
            bytes: Pool::new(),
            outs: Pool::new(),
            pieces: Pool::new(),
            events: Pool::new(),
        }
    }
}

/// Runs `work` on the items `next` produces, on `threads` threads, and hands
/// the results to `take` in the items' order. At most a fixed number of
/// items are in flight (see [`IN_FLIGHT`]). The first error
/// of `take`, else of `next`, is returned; `take`'s come first because it
/// sees earlier items.
fn ordered<T, R, E>(
    threads: usize,
    mut next: impl FnMut() -> Result<Option<T>, E> + Send,
    work: impl Fn(T) -> R + Sync,
    mut take: impl FnMut(R) -> Result<(), E>,
) -> Result<(), E>
where
    T: Send,
    R: Send,
    E: Send,
{
    type Job<T, R> = (T, SyncSender<R>);
    let (job_tx, job_rx) = sync_channel::<Job<T, R>>(threads);
    let (order_tx, order_rx) = sync_channel::<Receiver<R>>(IN_FLIGHT * threads);
    let job_rx = Mutex::new(job_rx);
    let (job_rx, work) = (&job_rx, &work);
    std::thread::scope(move |s| {
        for _ in 0..threads {
            s.spawn(move || loop {
                let job = job_rx.lock().unwrap_or_else(|p| p.into_inner()).recv();
                let Ok((item, done)) = job else { break };
                // The merge may have stopped at an error: nobody listens.
                let _ = done.send(work(item));
            });
        }
        let producer = s.spawn(move || -> Result<(), E> {
            while let Some(item) = next()? {
                let (done, result) = sync_channel(1);
                if job_tx.send((item, done)).is_err() || order_tx.send(result).is_err() {
                    break;
                }
            }
            Ok(())
        });
        let mut taken = Ok(());
        for result in order_rx.iter() {
            let Ok(r) = result.recv() else { break };
            if let Err(e) = take(r) {
                taken = Err(e);
                break;
            }
        }
        // Unblocks the producer, which then closes the job queue.
        drop(order_rx);
        let produced = producer
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p));
        taken.and(produced)
    })
}

/// Where the chunk of `input` that starts at `pos` ends: at the last line
/// end within `chunk` bytes, else at the first one after.
fn cut(input: &[u8], pos: usize, chunk: usize) -> usize {
    let lim = pos.saturating_add(chunk).min(input.len());
    if lim == input.len() {
        return lim;
    }
    match memchr::memrchr(b'\n', &input[pos..lim]) {
        Some(i) => pos + i + 1,
        None => memchr::memchr(b'\n', &input[lim..]).map_or(input.len(), |i| lim + i + 1),
    }
}

/// Chunks of an in-memory input: (byte offset, chunk).
fn slice_chunks<'a>(
    input: &'a [u8],
    chunk: usize,
) -> impl FnMut() -> Result<Option<(u64, &'a [u8])>, GcodeError> + Send {
    let mut pos = 0;
    move || {
        if pos >= input.len() {
            return Ok(None);
        }
        let end = cut(input, pos, chunk);
        let item = (pos as u64, &input[pos..end]);
        pos = end;
        Ok(Some(item))
    }
}

/// Chunks of a file, read as they are needed. Every read fills the buffer to
/// a set size (or the end of the file), so the cuts depend only on the
/// content and both passes cut the same file the same way.
struct FileChunks {
    file: File,
    path: PathBuf,
    chunk: usize,
    carry: Vec<u8>,
    offset: u64,
    eof: bool,
}

impl FileChunks {
    fn open(path: &Path, chunk: usize) -> Result<Self, GcodeError> {
        let file = File::open(path).map_err(|source| GcodeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(FileChunks {
            file,
            path: path.to_path_buf(),
            chunk: chunk.max(1),
            carry: Vec::new(),
            offset: 0,
            eof: false,
        })
    }

    fn next(&mut self, pool: &Pool<u8>) -> Result<Option<(u64, Vec<u8>)>, GcodeError> {
        let mut buf = pool.take(self.chunk.max(self.carry.len()));
        buf.append(&mut self.carry);
        let mut target = self.chunk;
        loop {
            while !self.eof && buf.len() < target {
                let want = target - buf.len();
                buf.reserve_exact(want);
                let n = (&mut self.file)
                    .take(want as u64)
                    .read_to_end(&mut buf)
                    .map_err(|source| GcodeError::Io {
                        path: self.path.clone(),
                        source,
                    })?;
                self.eof = n < want;
            }
            if buf.is_empty() {
                return Ok(None);
            }
            if self.eof {
                break;
            }
            match memchr::memrchr(b'\n', &buf) {
                Some(i) => {
                    self.carry.extend_from_slice(&buf[i + 1..]);
                    buf.truncate(i + 1);
                    break;
                }
                // The scan reports the line as too long.
                None if buf.len() > MAX_LINE => break,
                None => target += self.chunk,
            }
        }
        let offset = self.offset;
        self.offset += buf.len() as u64;
        Ok(Some((offset, buf)))
    }
}

/// Where the input comes from.
pub(crate) enum Source<'a> {
    Bytes(&'a [u8]),
    File(&'a Path),
}

/// Runs `f` with the chunk producer of `src`; items are (index, offset,
/// chunk).
fn with_chunks<'a, T>(
    src: &Source<'a>,
    chunk: usize,
    pool: &Pool<u8>,
    f: impl FnOnce(&mut Producer<'a, '_>) -> T,
) -> Result<T, GcodeError> {
    let mut k = 0;
    match *src {
        Source::Bytes(input) => {
            let mut next = slice_chunks(input, chunk);
            Ok(f(&mut || {
                let item = next()?.map(|(o, c)| (k, o, Chunk::Slice(c)));
                k += 1;
                Ok(item)
            }))
        }
        Source::File(path) => {
            let mut chunks = FileChunks::open(path, chunk)?;
            Ok(f(&mut || {
                let item = chunks.next(pool)?.map(|(o, c)| (k, o, Chunk::Owned(c)));
                k += 1;
                Ok(item)
            }))
        }
    }
}

/// The chunk producer [`with_chunks`] lends.
type Producer<'a, 'f> =
    dyn FnMut() -> Result<Option<(usize, u64, Chunk<'a>)>, GcodeError> + Send + 'f;

/// A chunk borrowed from memory or read from a file.
enum Chunk<'a> {
    Slice(&'a [u8]),
    Owned(Vec<u8>),
}

impl Chunk<'_> {
    fn bytes(&self) -> &[u8] {
        match self {
            Chunk::Slice(s) => s,
            Chunk::Owned(v) => v,
        }
    }

    fn recycle(self, pool: &Pool<u8>) {
        if let Chunk::Owned(v) = self {
            pool.give(v);
        }
    }
}

/// Each chunk's byte offset and the state at its first line.
pub(crate) type Checkpoints = Vec<(u64, Checkpoint)>;

/// Pass one on `threads` threads: feeds `an` exactly the lines the
/// sequential pass would read and returns a checkpoint per chunk.
pub(crate) fn analyse(
    src: &Source,
    par: Parallelism,
    pools: &Pools,
    an: &mut Analyzer,
) -> Result<Checkpoints, GcodeError> {
    let mut checkpoints = Vec::new();
    let (bytes, pieces) = (&pools.bytes, &pools.pieces);
    with_chunks(src, par.chunk_bytes, bytes, |next| {
        ordered(
            par.threads,
            next,
            |(_, off, c)| {
                let s = scan(c.bytes(), pieces.take(0));
                (off, c, s)
            },
            |(off, c, s)| {
                checkpoints.push((off, an.checkpoint()));
                let b = c.bytes();
                for p in &s.pieces {
                    match *p {
                        Piece::Line(start, end) => an.feed(&b[start..end])?,
                        Piece::Run {
                            start,
                            end,
                            lines,
                            last_extrusion,
                        } => an.skip(&b[start..end], lines, last_extrusion)?,
                    }
                }
                let too_long = s.too_long;
                pieces.give(s.pieces);
                c.recycle(bytes);
                match too_long {
                    Some(_) => Err(GcodeError::LineTooLong {
                        line: an.lines() + 1,
                    }),
                    None => Ok(()),
                }
            },
        )
    })??;
    Ok(checkpoints)
}

/// One chunk rewritten by a worker.
struct Rewritten<'a> {
    k: usize,
    chunk: Chunk<'a>,
    out: Vec<u8>,
    spec: Speculation,
    splice: Option<Splice>,
    counts: RegradeCounts,
    error: Option<GcodeError>,
}

/// A chunk's blind stretch: bytes `from..to` of the chunk, redone by the
/// merge, go at `out_at` of the worker's output.
#[derive(Clone, Copy, Debug)]
struct Splice {
    from: usize,
    to: usize,
    out_at: usize,
}

/// Whether `rest` may hold a `G92` (the only way a blind stretch ends): some
/// `92` right after `G`/`g` and any leading zeros. (Absolute-E files from
/// Cura or Slic3r reset E only near the start and the end.)
fn may_reset(rest: &[u8]) -> bool {
    memchr::memmem::find_iter(rest, b"92").any(|p| {
        let before = rest[..p].iter().rev().find(|&&c| c != b'0');
        matches!(before, Some(b'G' | b'g'))
    })
}

/// Pass two over a chunk by a speculating rewriter: as [`rewrite_block`],
/// but the lines of a blind stretch are left out of `out` and located; it
/// stops early when the rewriter gives up ([`Phase::Dirty`]).
fn speculate(
    rw: &mut Rewriter,
    block: &[u8],
    mut line: u64,
    out: &mut Vec<u8>,
) -> Result<Option<Splice>, GcodeError> {
    let mut splice = None;
    let mut run = 0;
    let mut start = 0;
    while start < block.len() {
        // Plain lines change no phase.
        line += rw.fast_lines(block, &mut start, &mut run, out);
        if start >= block.len() {
            break;
        }
        let end = line_end(block, start);
        line += 1;
        if end - start > MAX_LINE {
            return Err(GcodeError::LineTooLong { line });
        }
        let (c, _) = split_ending(&block[start..end]);
        let before = rw.phase();
        if let Some(new) = rw.feed(c) {
            out.extend_from_slice(&block[run..start]);
            out.extend_from_slice(new);
            // The line ending goes out with the next run.
            run = start + c.len();
        }
        match (before, rw.phase()) {
            (_, Phase::Dirty) => return Ok(None),
            (Phase::Open, Phase::Blind) => {
                out.extend_from_slice(&block[run..start]);
                splice = Some(Splice {
                    from: start,
                    to: block.len(),
                    out_at: out.len(),
                });
                if !may_reset(&block[end..]) {
                    // The stretch runs to the chunk's end: the merge redoes it
                    // all, so reading on would be wasted.
                    return Ok(splice);
                }
            }
            (Phase::Blind, Phase::Resumed) => {
                if let Some(s) = &mut splice {
                    s.to = end;
                }
                run = end;
            }
            _ => {}
        }
        start = end;
    }
    if rw.phase() != Phase::Blind {
        out.extend_from_slice(&block[run..]);
    }
    Ok(splice)
}

/// Pass two on `threads` threads: hands the rewritten bytes to `sink` in
/// order and returns the counts and the running E state at the end.
pub(crate) fn rewrite(
    src: &Source,
    par: Parallelism,
    pools: &Pools,
    plan: &Plan,
    rule: EModeRule,
    checkpoints: &[(u64, Checkpoint)],
    mut sink: impl FnMut(&[u8]) -> Result<(), GcodeError>,
) -> Result<(RegradeCounts, ERunning), GcodeError> {
    let mut prefix_max = Vec::with_capacity(plan.regions.len());
    let mut m = 0;
    for r in &plan.regions {
        m = m.max(r.start);
        prefix_max.push(m);
    }
    let prefix_max = &prefix_max;
    let changed = |path: PathBuf| GcodeError::Io {
        path,
        source: std::io::Error::other("the file changed between the two passes"),
    };
    let path = match *src {
        Source::File(p) => p.to_path_buf(),
        Source::Bytes(_) => PathBuf::from("<input>"),
    };
    let mut counts = RegradeCounts::default();
    let mut running = ERunning::default();
    let (bytes, outs, events) = (&pools.bytes, &pools.outs, &pools.events);
    with_chunks(src, par.chunk_bytes, bytes, |next| {
        ordered(
            par.threads,
            next,
            |(k, off, chunk)| {
                let mut r = Rewritten {
                    k,
                    chunk,
                    out: Vec::new(),
                    spec: Speculation::default(),
                    splice: None,
                    counts: RegradeCounts::default(),
                    error: None,
                };
                let Some((at, cp)) = checkpoints.get(k) else {
                    r.error = Some(changed(path.clone()));
                    return r;
                };
                if *at != off {
                    r.error = Some(changed(path.clone()));
                    return r;
                }
                let b = r.chunk.bytes();
                let mut out = outs.take(b.len() + b.len() / 16 + 64);
                let mut rw = Rewriter::resume(plan, rule, cp, prefix_max, None);
                rw.recycle_events(events.take(0));
                match speculate(&mut rw, b, cp.line, &mut out) {
                    Ok(splice) => r.splice = splice,
                    Err(e) => r.error = Some(e),
                }
                r.counts = RegradeCounts::of(&rw.summary);
                r.spec = rw.take_speculation().unwrap_or_default();
                r.out = out;
                r
            },
            |mut r| {
                if r.spec.dirty {
                    // Redone here, after its predecessor, with the exact E state.
                    let cp = &checkpoints[r.k].1;
                    let mut rw = Rewriter::resume(plan, rule, cp, prefix_max, Some(running));
                    let mut line = cp.line;
                    r.out.clear();
                    rewrite_block(&mut rw, r.chunk.bytes(), &mut line, &mut r.out)?;
                    running = rw.running();
                    counts.add(&RegradeCounts::of(&rw.summary));
                } else if let Some(e) = r.error {
                    return Err(e);
                } else if let (Some(sp), Some(blind)) = (r.splice, &r.spec.blind) {
                    // The lines before the stretch, the stretch redone with the
                    // exact E state, then the lines after it.
                    running.replay(&r.spec.events[..blind.events]);
                    counts.add(&blind.counts);
                    sink(&r.out[..sp.out_at])?;
                    let mut rw = Rewriter::from_snapshot(plan, &blind.state, running);
                    let mut line = blind.state.line;
                    let mut redone = outs.take(sp.to - sp.from);
                    rewrite_block(
                        &mut rw,
                        &r.chunk.bytes()[sp.from..sp.to],
                        &mut line,
                        &mut redone,
                    )?;
                    sink(&redone)?;
                    outs.give(redone);
                    running = rw.running();
                    counts.add(&RegradeCounts::of(&rw.summary));
                    if let Some(at_end) = blind.end {
                        running.replay(&r.spec.events[blind.events..]);
                        counts.add(&r.counts.since(&at_end));
                    }
                    r.out.drain(..sp.out_at);
                } else {
                    running.replay(&r.spec.events);
                    counts.add(&r.counts);
                }
                sink(&r.out)?;
                events.give(r.spec.events);
                outs.give(r.out);
                r.chunk.recycle(bytes);
                Ok(())
            },
        )
    })??;
    Ok((counts, running))
}

#[cfg(test)]
mod tests {
    use super::super::tests::opts;
    use super::super::{regrade_bytes_with, regrade_file_with, RegradeOptions};
    use super::Parallelism;

    /// A small linear congruential generator: varied but reproducible input.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 >> 33
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
        fn unit(&mut self) -> f64 {
            self.below(1_000_000) as f64 / 1e6
        }
    }

    /// G-code with everything the passes carry from line to line: absolute
    /// and relative E with M82/M83 switches (and stretches of absolute E
    /// without a `G92 E`), resets, numbered lines with checksums, arcs,
    /// wipes, bridges with their own stated height, Z hops, G91 moves,
    /// firmware retraction and (optionally) CRLF endings.
    fn varied(seed: u64, crlf: bool) -> Vec<u8> {
        let mut r = Lcg(seed);
        let mut lines: Vec<String> = vec![
            "; generated by a test".into(),
            "G21".into(),
            "G90".into(),
            if seed.is_multiple_of(2) { "M83" } else { "M82" }.into(),
            "G92 E0".into(),
        ];
        let mut relative = seed.is_multiple_of(2);
        let mut e = 0.0f64;
        let mut z = 0.0f64;
        let mut n = 1u32;
        for layer in 0..(30 + r.below(30)) {
            let h = 0.05 + 0.01 * r.below(25) as f64;
            z += h;
            lines.push(";LAYER_CHANGE".into());
            lines.push(format!(";Z:{z:.4}"));
            lines.push(format!(";HEIGHT:{h:.4}"));
            lines.push(format!("G1 Z{z:.3} F7800"));
            if r.below(4) == 0 {
                relative = !relative;
                lines.push(if relative { "M83" } else { "M82" }.into());
                if r.below(2) == 0 {
                    e = 0.0;
                    lines.push("G92 E0".into());
                }
            }
            for i in 0..(20 + r.below(200)) {
                let (x, y) = (100.0 + 30.0 * r.unit(), 100.0 + 30.0 * r.unit());
                let d = 0.01 + 0.2 * r.unit();
                let word = |e: &mut f64, d: f64| {
                    if relative {
                        format!("E{d:.5}")
                    } else {
                        *e += d;
                        format!("E{:.5}", *e)
                    }
                };
                let line = match r.below(40) {
                    0 => {
                        let w = word(&mut e, -0.8);
                        format!("G1 {w} F2100")
                    }
                    1 => format!("G1 Z{:.3} F9000\nG1 X{x:.3} Y{y:.3}\nG1 Z{z:.3}", z + 0.4),
                    2 => format!("G1 X{x:.3} Y{y:.3} F9000"),
                    3 => {
                        let w = word(&mut e, d);
                        format!("G2 X{x:.3} Y{y:.3} I1.5 J-2 {w}")
                    }
                    4 => {
                        let w = word(&mut e, d);
                        format!("G3 X{x:.3} Y{y:.3} R4 {w} F1200")
                    }
                    5 => ";TYPE:External perimeter".into(),
                    6 => ";WIDTH:0.45".into(),
                    7 => {
                        lines.push(";WIPE_START".into());
                        let w = word(&mut e, -0.3);
                        lines.push(format!("G1 X{x:.3} Y{y:.3} {w}"));
                        ";WIPE_END".into()
                    }
                    8 => format!(";HEIGHT:{:.4}", h * 2.0),
                    9 => format!(";HEIGHT:{h:.4}"),
                    10 => {
                        let w = word(&mut e, d);
                        let body = format!("N{n} G1 X{x:.3} Y{y:.3} {w}");
                        n += 1;
                        let sum = body.bytes().fold(0u8, |a, b| a ^ b);
                        format!("{body}*{sum}")
                    }
                    11 => "G91\nG1 Z1 E-1\nG1 X2 Y-1\nG1 E1\nG1 Z-1\nG90".into(),
                    12 => "G10\nG11".into(),
                    13 if r.below(8) == 0 => {
                        e = 0.0;
                        "G92 E0".into()
                    }
                    14 => format!("M106 S{}", r.below(256)),
                    20 => "M204 P800\nT0\nG1 X1 Y1 F9000 ; travel\nG92 E0".into(),
                    15 => format!("G1 X{x:.3} Y{y:.3} E{d:.5} ; comment {i}"),
                    16 => String::new(),
                    17 => format!("G1 X{x:.2} Y{y:.2} E0"),
                    18 if r.below(4) == 0 => format!("G1 X{x:.3} Y{y:.3} E{d:.5} E{:.5}", d * 2.0),
                    _ => {
                        let w = word(&mut e, d);
                        format!("G1 X{x:.3} Y{y:.3} {w}")
                    }
                };
                lines.push(line);
            }
            if layer % 7 == 3 {
                lines.push("; z_offset = 0".into());
            }
        }
        lines.push("G1 Z40 F600".into());
        lines.push("M84".into());
        let end = if crlf { "\r\n" } else { "\n" };
        let mut s = lines.join("\n").replace('\n', end);
        if !seed.is_multiple_of(3) {
            s.push_str(end);
        }
        s.into_bytes()
    }

    fn par(threads: usize, chunk_bytes: usize) -> Parallelism {
        Parallelism {
            threads,
            chunk_bytes,
        }
    }

    /// The sequential passes' output and summary (or error), and every split
    /// of the same input, must agree exactly.
    fn agree(g: &[u8], o: &RegradeOptions, chunks: &[usize]) {
        let want = regrade_bytes_with(g, o, Parallelism::sequential()).map_err(|e| e.to_string());
        for &c in chunks {
            for t in [2, 3] {
                let got = regrade_bytes_with(g, o, par(t, c)).map_err(|e| e.to_string());
                if got != want {
                    let (Ok((a, _)), Ok((b, _))) = (&got, &want) else {
                        panic!(
                            "threads {t}, chunk {c}: {:?} vs {:?}",
                            got.err(),
                            want.err()
                        );
                    };
                    let line = a
                        .split(|&b| b == b'\n')
                        .zip(b.split(|&b| b == b'\n'))
                        .position(|(x, y)| x != y);
                    panic!("threads {t}, chunk {c}: output differs at line {line:?} (or in the summary)");
                }
            }
        }
    }

    /// Both passes at chunk sizes from one byte up: the same bytes, plan
    /// and summary as the sequential passes (the seeds in two tests, which
    /// run side by side).
    /// The bytes of [`splits_match`]'s files split at every byte.
    const ONE_BYTE_PREFIX: usize = 12 * 1024;

    fn splits_match(seeds: std::ops::Range<u64>) {
        for seed in seeds {
            let g = varied(seed, seed % 4 == 1);
            let o = RegradeOptions {
                relative_e: (seed % 5 == 0).then_some(true),
                ..opts(0.04)
            };
            let (_, s) = regrade_bytes_with(&g, &o, Parallelism::sequential()).unwrap();
            assert!(s.layers_changed > 5 && s.moves_scaled > 100, "{s:?}");
            agree(&g, &o, &[50, 777, 4096, 65536, 1 << 20]);
            // A split at every byte, over the first few layers (each kind
            // of line is there; the whole file at one byte a piece was two
            // thirds of the library's test time).
            let cut = g[ONE_BYTE_PREFIX.min(g.len())..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(g.len(), |i| ONE_BYTE_PREFIX + i + 1);
            agree(&g[..cut], &o, &[1]);
        }
    }

    #[test]
    fn splits_match_the_sequential_passes() {
        splits_match(0..6);
    }

    #[test]
    fn splits_match_the_sequential_passes_more_seeds() {
        splits_match(6..12);
    }

    /// Pass one's fast paths (plain moves, inert lines, staying settled
    /// across commands and comments that change nothing) must find exactly
    /// what the lexer finds line by line, with the sequential and the
    /// parallel merge.
    #[test]
    fn pass_one_fast_paths_match_the_lexer() {
        use super::super::layers::Analyzer;
        use super::super::machine::EModeRule;
        for seed in 0..12 {
            let g = varied(seed, seed % 4 == 1);
            let lines = || {
                g.split_inclusive(|&b| b == b'\n')
                    .map(super::super::lexer::split_ending)
            };
            let mut fast = Analyzer::new(EModeRule::Marlin, false);
            let mut slow = Analyzer::new(EModeRule::Marlin, false);
            for (c, _) in lines() {
                fast.feed(c).unwrap();
                slow.feed_through_the_lexer(c).unwrap();
            }
            let (fast, slow) = (fast.finish().unwrap(), slow.finish().unwrap());
            assert_eq!(format!("{fast:?}"), format!("{slow:?}"), "seed {seed}");
            for chunk in [1, 333, 65536] {
                let mut an = Analyzer::new(EModeRule::Marlin, false);
                let src = super::Source::Bytes(&g);
                super::analyse(&src, par(2, chunk), &super::Pools::new(), &mut an).unwrap();
                let merged = an.finish().unwrap();
                assert_eq!(format!("{merged:?}"), format!("{slow:?}"), "seed {seed}");
            }
        }
    }

    /// `text` with each line's content (without its `\n`) replaced by what
    /// `f` gives, and kept where it gives `None`.
    fn map_lines(text: &str, f: impl Fn(&str) -> Option<String>) -> String {
        text.split_inclusive('\n')
            .map(|l| {
                let (c, end) = l.split_at(l.trim_end_matches('\n').len());
                f(c).map_or_else(|| l.to_string(), |new| new + end)
            })
            .collect()
    }

    /// Pass two's loop over plain lines (and inert commands) must write what
    /// the lexer's path writes: the same file with a comment on every `G1`
    /// line and its M/T commands in lower case takes the lexer everywhere.
    #[test]
    fn pass_two_fast_paths_match_the_lexer() {
        for seed in 0..12 {
            let g = String::from_utf8(varied(seed, false)).unwrap();
            let slow = map_lines(&g, |c| {
                if c.starts_with("G1 ") {
                    Some(format!("{c} ;c"))
                } else if c.starts_with('M') || c.starts_with('T') {
                    Some(c.to_ascii_lowercase())
                } else {
                    None
                }
            });
            let o = RegradeOptions {
                relative_e: (seed % 5 == 0).then_some(true),
                ..opts(0.04)
            };
            let seq = Parallelism::sequential();
            let (a, sa) = regrade_bytes_with(g.as_bytes(), &o, seq).unwrap();
            let (b, sb) = regrade_bytes_with(slow.as_bytes(), &o, seq).unwrap();
            let back = map_lines(&String::from_utf8(b).unwrap(), |c| {
                if let Some(c) = c.strip_suffix(" ;c") {
                    Some(c.to_string())
                } else if c.starts_with('m') || c.starts_with('t') {
                    Some(c.to_ascii_uppercase())
                } else {
                    None
                }
            });
            assert_eq!(String::from_utf8(a).unwrap(), back, "seed {seed}");
            assert_eq!(
                (sa.moves_scaled, sa.moves_kept, sa.lines_changed),
                (sb.moves_scaled, sb.moves_kept, sb.lines_changed)
            );
            // The lexer's path takes a move's E change as the difference of
            // two positions, the fast path as the word: the totals may differ
            // in the last bits.
            assert!(
                (sa.e_before - sb.e_before).abs() < 1e-9 * sa.e_before.abs().max(1.0),
                "seed {seed}: {sa:?} vs {sb:?}"
            );
            assert!((sa.e_after - sb.e_after).abs() < 1e-9 * sa.e_after.abs().max(1.0));
        }
    }

    #[test]
    fn layer_start_on_a_chunk_boundary() {
        let g = varied(7, false);
        let text = String::from_utf8(g.clone()).unwrap();
        let starts: Vec<usize> = text
            .match_indices(";LAYER_CHANGE")
            .map(|(i, _)| i)
            .collect();
        // A chunk of exactly the bytes before a layer's marker ends there.
        let chunks: Vec<usize> = starts[1..6].to_vec();
        for &c in &chunks {
            assert_eq!(
                super::cut(&g, 0, c),
                c,
                "the first chunk ends at the marker"
            );
        }
        agree(&g, &opts(0.04), &chunks);
    }

    #[test]
    fn errors_match_the_sequential_passes() {
        let mut g = varied(3, false);
        g.extend_from_slice(b"G20\nG1 X1 E1\n");
        agree(&g, &opts(0.04), &[100, 5000]);
        let mut g = varied(4, false);
        g.extend_from_slice(&vec![b'x'; super::MAX_LINE + 5]);
        g.extend_from_slice(b"\nG20\n");
        agree(&g, &opts(0.04), &[100, 5000]);
        agree(b"G28\nG1 Z5\n", &opts(0.04), &[3]);
        agree(&varied(5, false), &opts(0.2), &[1000]);
    }

    #[test]
    fn files_match_the_sequential_passes() {
        let dir = tempfile::tempdir().unwrap();
        let g = varied(9, true);
        let input = dir.path().join("in.gcode");
        std::fs::write(&input, &g).unwrap();
        let (want, ws) = regrade_bytes_with(&g, &opts(0.04), Parallelism::sequential()).unwrap();
        for c in [1, 999, 1 << 20] {
            let out = dir.path().join(format!("out-{c}.gcode"));
            let s = regrade_file_with(&input, &out, &opts(0.04), par(2, c)).unwrap();
            assert_eq!(std::fs::read(&out).unwrap(), want, "chunk {c}");
            assert_eq!(s, ws);
        }
        // In place.
        let s = regrade_file_with(&input, &input, &opts(0.04), par(2, 4096)).unwrap();
        assert_eq!(std::fs::read(&input).unwrap(), want);
        assert_eq!(s, ws);
    }

    #[test]
    fn slicer_files_match_the_sequential_passes() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/testdata/gcode");
        let Ok(entries) = std::fs::read_dir(&dir) else {
            eprintln!("skipping: {} is absent", dir.display());
            return;
        };
        let mut n = 0;
        for p in entries.map(|e| e.unwrap().path()) {
            if p.extension().is_some_and(|e| e == "gcode") {
                let g = std::fs::read(&p).unwrap();
                agree(&g, &opts(0.04), &[3000, 200_000]);
                agree(&g, &opts(0.01), &[50_000]);
                n += 1;
            }
        }
        assert!(n > 0, "no G-code in {}", dir.display());
    }
}
