//! Prusa binary G-code (`.bgcode`, libbgcode's `doc/specifications.md`): read,
//! change the G-code, write back with the same metadata, thumbnails and block
//! parameters.
//!
//! Layout: a 10-byte file header (`GCDE`, u32 version 1, u16 checksum type),
//! then blocks. Each block is a header (u16 type, u16 compression, u32
//! uncompressed size, and a u32 compressed size unless uncompressed), its
//! parameters (u16 encoding; thumbnails add u16 width and height), the data,
//! and a CRC32 of all of those when the file header asks for one.
//!
//! Why not the `binarygcode` crate (0.0.3, measured in a probe on
//! `libbgcode_mini_cube_ps2.8.1.bgcode`): its ASCII output differs from
//! libbgcode's on 5,202 diff lines of that file — it does not restore the
//! spaces MeatPack removes (`G1X42Y-4Z5F4800`) and prints metadata as raw INI —
//! and its writer picks its own compression levels and block layout, so it
//! cannot write a file back "with the same block parameters". The container is
//! small; the parts that need care (heatshrink, MeatPack) live in
//! [`heatshrink`](self) and `meatpack` and follow libbgcode's behaviour exactly.
//! Deflate uses `flate2` and CRC32 `crc32fast`, both already in the build
//! through `zip`.
//!
//! ```
//! use varilayer::bgcode::{
//!     is_bgcode, map_gcode, read_bgcode, BgCode, Block, ChecksumType, Compression, GcodeEncoding,
//! };
//! // A one-block file; map_gcode rewrites its G-code and keeps the format.
//! let file = BgCode {
//!     version: 1,
//!     checksum: ChecksumType::Crc32,
//!     blocks: vec![Block::gcode(b"G1 Z0.2\n", Compression::None, GcodeEncoding::None)],
//! };
//! let bytes = file.to_bytes();
//! assert!(is_bgcode(&bytes));
//! let out = map_gcode(&bytes, |g| Ok(g.to_ascii_lowercase())).unwrap();
//! assert_eq!(read_bgcode(&out).unwrap().gcode_text(), b"g1 z0.2\n");
//! ```

mod heatshrink;
mod meatpack;

use std::fmt;
use std::io::{Read, Write};

use thiserror::Error;

/// The magic number a binary G-code file starts with.
pub const MAGIC: &[u8; 4] = b"GCDE";

/// The only binary G-code version libbgcode writes and reads.
pub const VERSION: u32 = 1;

/// libbgcode's G-code block size: a block is closed before the line that would
/// take its text past this many bytes (`Binarizer::m_gcode_cache_size`).
pub const GCODE_BLOCK_TEXT_SIZE: usize = 65536;

/// The most a block's declared size may make us reserve up front.
const RESERVE_LIMIT: usize = 64 << 20;

/// Whether `bytes` is binary G-code (starts with the `GCDE` magic).
pub fn is_bgcode(bytes: &[u8]) -> bool {
    bytes.starts_with(MAGIC)
}

/// What went wrong reading or writing binary G-code. Block errors name the
/// block's index (0-based, in file order) and the byte offset of its header.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum BgcodeError {
    /// The file does not start with `GCDE`.
    #[error("not binary G-code: the file does not start with \"GCDE\"; pass a .bgcode file or plain text G-code")]
    NotBgcode,
    /// A version other than 1.
    #[error("binary G-code version {0} is not supported (only version 1); re-export with PrusaSlicer 2.7 or newer")]
    UnsupportedVersion(u32),
    /// A checksum type other than 0 (none) or 1 (CRC32).
    #[error("unknown checksum type {0} in the file header (expected 0 or 1); the file is damaged or not from libbgcode")]
    UnknownChecksumType(u16),
    /// The file ends inside a block.
    #[error("block {block} at byte {offset}: the file ends early ({needed} more bytes needed); the file was cut off, export it again")]
    Truncated {
        /// Block index.
        block: usize,
        /// Byte offset of the block header.
        offset: usize,
        /// Bytes missing.
        needed: usize,
    },
    /// The stored CRC32 does not match the block's bytes.
    #[error("block {block} ({kind}) at byte {offset}: CRC32 mismatch (stored {stored:#010x}, computed {computed:#010x}); the file is damaged, export it again")]
    BadCrc {
        /// Block index.
        block: usize,
        /// Byte offset of the block header.
        offset: usize,
        /// Block type name.
        kind: String,
        /// CRC stored in the file.
        stored: u32,
        /// CRC of the bytes read.
        computed: u32,
    },
    /// A block type outside 0–5.
    #[error("block {block} at byte {offset}: unknown block type {value} (expected 0-5); the file is damaged or from a newer format")]
    UnknownBlockType {
        /// Block index.
        block: usize,
        /// Byte offset of the block header.
        offset: usize,
        /// The type found.
        value: u16,
    },
    /// A compression outside 0–3.
    #[error("block {block} ({kind}) at byte {offset}: unknown compression {value} (expected 0 none, 1 deflate, 2 heatshrink 11/4, 3 heatshrink 12/4); the file is damaged or from a newer format")]
    UnknownCompression {
        /// Block index.
        block: usize,
        /// Byte offset of the block header.
        offset: usize,
        /// Block type name.
        kind: String,
        /// The compression found.
        value: u16,
    },
    /// A G-code encoding outside 0–2.
    #[error("block {block} (G-code) at byte {offset}: unknown G-code encoding {value} (expected 0 none, 1 MeatPack, 2 MeatPack with comments); the file is damaged or from a newer format")]
    UnknownEncoding {
        /// Block index.
        block: usize,
        /// Byte offset of the block header.
        offset: usize,
        /// The encoding found.
        value: u16,
    },
    /// The block's data does not decompress to its declared size.
    #[error(
        "block {block} ({kind}) at byte {offset}: {what}; the file is damaged, export it again"
    )]
    Decompress {
        /// Block index.
        block: usize,
        /// Byte offset of the block header.
        offset: usize,
        /// Block type name.
        kind: String,
        /// What failed.
        what: String,
    },
    /// The G-code transformation given to [`map_gcode`] failed.
    #[error("{0}")]
    Transform(String),
}

/// Block types (spec "Block header").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockKind {
    /// 0: producer and similar key=value pairs.
    FileMetadata,
    /// 1: G-code.
    Gcode,
    /// 2: the slicer's configuration.
    SlicerMetadata,
    /// 3: what the printer checks (model, nozzle, …).
    PrinterMetadata,
    /// 4: print time, filament used, …
    PrintMetadata,
    /// 5: one thumbnail image.
    Thumbnail,
}

impl BlockKind {
    fn from_u16(v: u16) -> Option<Self> {
        Some(match v {
            0 => Self::FileMetadata,
            1 => Self::Gcode,
            2 => Self::SlicerMetadata,
            3 => Self::PrinterMetadata,
            4 => Self::PrintMetadata,
            5 => Self::Thumbnail,
            _ => return None,
        })
    }

    /// The type number written in the block header.
    pub fn code(self) -> u16 {
        match self {
            Self::FileMetadata => 0,
            Self::Gcode => 1,
            Self::SlicerMetadata => 2,
            Self::PrinterMetadata => 3,
            Self::PrintMetadata => 4,
            Self::Thumbnail => 5,
        }
    }

    /// Size of the block parameters in bytes.
    pub fn params_len(self) -> usize {
        if self == Self::Thumbnail {
            6
        } else {
            2
        }
    }
}

impl fmt::Display for BlockKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::FileMetadata => "file metadata",
            Self::Gcode => "G-code",
            Self::SlicerMetadata => "slicer metadata",
            Self::PrinterMetadata => "printer metadata",
            Self::PrintMetadata => "print metadata",
            Self::Thumbnail => "thumbnail",
        })
    }
}

/// Block compression (spec "Block header").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// 0: stored as is.
    None,
    /// 1: zlib-wrapped deflate.
    Deflate,
    /// 2: heatshrink, window 2^11, lookahead 2^4.
    Heatshrink11_4,
    /// 3: heatshrink, window 2^12, lookahead 2^4 (PrusaSlicer's G-code default).
    Heatshrink12_4,
}

impl Compression {
    fn from_u16(v: u16) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::Deflate,
            2 => Self::Heatshrink11_4,
            3 => Self::Heatshrink12_4,
            _ => return None,
        })
    }

    /// The compression number written in the block header.
    pub fn code(self) -> u16 {
        match self {
            Self::None => 0,
            Self::Deflate => 1,
            Self::Heatshrink11_4 => 2,
            Self::Heatshrink12_4 => 3,
        }
    }

    fn heatshrink(self) -> Option<heatshrink::Params> {
        let window_bits = match self {
            Self::Heatshrink11_4 => 11,
            Self::Heatshrink12_4 => 12,
            _ => return None,
        };
        Some(heatshrink::Params {
            window_bits,
            lookahead_bits: 4,
        })
    }

    /// Compresses `data`.
    fn compress(self, data: &[u8]) -> Vec<u8> {
        match self {
            Self::None => data.to_vec(),
            Self::Deflate => {
                let mut e =
                    flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                e.write_all(data).expect("writing to a Vec cannot fail");
                e.finish().expect("writing to a Vec cannot fail")
            }
            Self::Heatshrink11_4 | Self::Heatshrink12_4 => {
                heatshrink::compress(data, self.heatshrink().expect("heatshrink variant"))
            }
        }
    }

    /// Expands `payload` to `size` bytes, or says why it cannot.
    fn decompress(self, payload: &[u8], size: usize) -> Result<Vec<u8>, String> {
        match self {
            Self::None => Ok(payload.to_vec()),
            Self::Deflate => {
                // Reserve what the header claims only up to a sane bound, and
                // never inflate past one byte more than it claims: a damaged
                // size must give an error, not an out-of-memory abort.
                let mut out = Vec::with_capacity(size.min(RESERVE_LIMIT));
                flate2::read::ZlibDecoder::new(payload)
                    .take(size as u64 + 1)
                    .read_to_end(&mut out)
                    .map_err(|e| format!("deflate data is invalid ({e})"))?;
                if out.len() != size {
                    return Err(format!(
                        "deflate data expands to {} bytes, the header says {size}",
                        out.len()
                    ));
                }
                Ok(out)
            }
            Self::Heatshrink11_4 | Self::Heatshrink12_4 => {
                let p = self.heatshrink().expect("heatshrink variant");
                heatshrink::decompress(payload, p, size).map_err(|e| match e {
                    heatshrink::DecodeError::TooLong { expected } => {
                        format!("heatshrink data expands past the {expected} bytes the header says")
                    }
                    heatshrink::DecodeError::TooShort { expected, got } => format!(
                        "heatshrink data expands to {got} bytes, the header says {expected}"
                    ),
                })
            }
        }
    }
}

impl fmt::Display for Compression {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Deflate => "deflate",
            Self::Heatshrink11_4 => "heatshrink 11/4",
            Self::Heatshrink12_4 => "heatshrink 12/4",
        })
    }
}

/// G-code block encodings (spec "GCode" parameters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GcodeEncoding {
    /// 0: plain text.
    None,
    /// 1: MeatPack, comments removed.
    MeatPack,
    /// 2: MeatPack keeping comment lines (PrusaSlicer's default).
    MeatPackComments,
}

impl GcodeEncoding {
    fn from_u16(v: u16) -> Option<Self> {
        Some(match v {
            0 => Self::None,
            1 => Self::MeatPack,
            2 => Self::MeatPackComments,
            _ => return None,
        })
    }

    /// The encoding number written in the block parameters.
    pub fn code(self) -> u16 {
        match self {
            Self::None => 0,
            Self::MeatPack => 1,
            Self::MeatPackComments => 2,
        }
    }

    fn encode(self, text: &[u8]) -> Vec<u8> {
        match self {
            Self::None => text.to_vec(),
            Self::MeatPack => meatpack::encode(text, false),
            Self::MeatPackComments => meatpack::encode(text, true),
        }
    }

    fn decode(self, data: &[u8]) -> Vec<u8> {
        match self {
            Self::None => data.to_vec(),
            Self::MeatPack | Self::MeatPackComments => meatpack::decode(data),
        }
    }
}

/// Whether blocks carry a checksum (file header).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChecksumType {
    /// 0: no checksum.
    None,
    /// 1: CRC32 (IEEE) over block header, parameters and data.
    Crc32,
}

/// One block: its type, compression, raw parameters, the stored (compressed)
/// bytes and the uncompressed data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    /// Block type.
    pub kind: BlockKind,
    /// Compression of the stored bytes.
    pub compression: Compression,
    /// Raw parameter bytes: the u16 encoding (or image format), and for
    /// thumbnails u16 width and u16 height.
    pub params: Vec<u8>,
    /// The data as stored in the file (compressed unless `compression` is none).
    pub payload: Vec<u8>,
    /// The uncompressed data (still MeatPack-encoded for G-code blocks with
    /// encoding 1 or 2).
    pub data: Vec<u8>,
    /// Byte offset of the block header in the file it was read from (0 for
    /// blocks made here).
    pub offset: usize,
}

impl Block {
    /// A new block holding `data`, compressed with `compression`.
    pub fn new(kind: BlockKind, compression: Compression, params: Vec<u8>, data: Vec<u8>) -> Self {
        Block {
            kind,
            compression,
            payload: compression.compress(&data),
            params,
            data,
            offset: 0,
        }
    }

    /// A G-code block holding `text`, encoded and compressed as asked.
    pub fn gcode(text: &[u8], compression: Compression, encoding: GcodeEncoding) -> Self {
        let params = encoding.code().to_le_bytes().to_vec();
        Block::new(BlockKind::Gcode, compression, params, encoding.encode(text))
    }

    /// The first parameter: the encoding (metadata, G-code) or image format
    /// (thumbnail: 0 PNG, 1 JPG, 2 QOI).
    pub fn encoding(&self) -> u16 {
        self.param(0)
    }

    /// The u16 parameter at `index` (0 when the parameters are too short).
    fn param(&self, index: usize) -> u16 {
        match self.params.get(2 * index..2 * index + 2) {
            Some(b) => u16::from_le_bytes([b[0], b[1]]),
            None => 0,
        }
    }

    /// The G-code encoding of a G-code block.
    pub fn gcode_encoding(&self) -> Option<GcodeEncoding> {
        (self.kind == BlockKind::Gcode)
            .then(|| GcodeEncoding::from_u16(self.encoding()))
            .flatten()
    }

    /// The decoded text of a G-code block (what libbgcode's decoder yields).
    pub fn gcode_text(&self) -> Option<Vec<u8>> {
        self.gcode_encoding().map(|e| e.decode(&self.data))
    }

    /// Thumbnail width and height.
    pub fn thumbnail_size(&self) -> Option<(u16, u16)> {
        (self.kind == BlockKind::Thumbnail).then(|| (self.param(1), self.param(2)))
    }

    /// The block as written: header, parameters, data, and a CRC32 when asked.
    fn write(&self, checksum: ChecksumType, out: &mut Vec<u8>) {
        let start = out.len();
        out.extend(self.kind.code().to_le_bytes());
        out.extend(self.compression.code().to_le_bytes());
        out.extend((self.data.len() as u32).to_le_bytes());
        if self.compression != Compression::None {
            out.extend((self.payload.len() as u32).to_le_bytes());
        }
        out.extend(&self.params);
        out.extend(&self.payload);
        if checksum == ChecksumType::Crc32 {
            let crc = crc32fast::hash(&out[start..]);
            out.extend(crc.to_le_bytes());
        }
    }
}

/// A whole binary G-code file: header fields and the blocks in file order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BgCode {
    /// Format version (1).
    pub version: u32,
    /// Whether blocks carry CRC32s.
    pub checksum: ChecksumType,
    /// The blocks in file order.
    pub blocks: Vec<Block>,
}

/// Parses binary G-code, verifying every CRC32 and decompressing every block.
pub fn read_bgcode(bytes: &[u8]) -> Result<BgCode, BgcodeError> {
    if !is_bgcode(bytes) || bytes.len() < 10 {
        return Err(BgcodeError::NotBgcode);
    }
    let version = u32::from_le_bytes(bytes[4..8].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(BgcodeError::UnsupportedVersion(version));
    }
    let checksum = match u16::from_le_bytes([bytes[8], bytes[9]]) {
        0 => ChecksumType::None,
        1 => ChecksumType::Crc32,
        v => return Err(BgcodeError::UnknownChecksumType(v)),
    };
    let crc_len = if checksum == ChecksumType::Crc32 {
        4
    } else {
        0
    };
    // The headers are walked in order (each says where the next begins); the
    // blocks are then checked and expanded on every core. The first error in
    // file order wins, as if one pass had read the file.
    let mut spans = Vec::new();
    let mut header_error = None;
    let mut pos = 10;
    while pos < bytes.len() {
        match block_span(bytes, pos, spans.len(), crc_len) {
            Ok(span) => {
                pos = span.end + crc_len;
                spans.push(span);
            }
            Err(e) => {
                header_error = Some(e);
                break;
            }
        }
    }
    let blocks = crate::cores::in_order(spans.len(), |i| read_block(bytes, &spans[i], i, crc_len))
        .into_iter()
        .collect::<Result<Vec<Block>, _>>()?;
    if let Some(e) = header_error {
        return Err(e);
    }
    Ok(BgCode {
        version,
        checksum,
        blocks,
    })
}

/// Where one block's parts lie in the file, read from its header.
struct Span {
    offset: usize,
    kind: BlockKind,
    compression: Compression,
    uncompressed: usize,
    params_at: usize,
    data_at: usize,
    end: usize,
}

/// The header of the block `index` at `offset`, checked against the file's length.
fn block_span(
    bytes: &[u8],
    offset: usize,
    index: usize,
    crc_len: usize,
) -> Result<Span, BgcodeError> {
    let need = |n: usize| -> Result<(), BgcodeError> {
        if offset + n > bytes.len() {
            Err(BgcodeError::Truncated {
                block: index,
                offset,
                needed: offset + n - bytes.len(),
            })
        } else {
            Ok(())
        }
    };
    need(8)?;
    let u16_at = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
    let type_code = u16_at(offset);
    let kind = BlockKind::from_u16(type_code).ok_or(BgcodeError::UnknownBlockType {
        block: index,
        offset,
        value: type_code,
    })?;
    let comp_code = u16_at(offset + 2);
    let compression =
        Compression::from_u16(comp_code).ok_or_else(|| BgcodeError::UnknownCompression {
            block: index,
            offset,
            kind: kind.to_string(),
            value: comp_code,
        })?;
    let uncompressed = u32_at(offset + 4) as usize;
    let header_len = if compression == Compression::None {
        8
    } else {
        12
    };
    need(header_len)?;
    let stored = if compression == Compression::None {
        uncompressed
    } else {
        u32_at(offset + 8) as usize
    };
    let params_at = offset + header_len;
    let data_at = params_at + kind.params_len();
    let end = data_at + stored;
    need(end + crc_len - offset)?;
    Ok(Span {
        offset,
        kind,
        compression,
        uncompressed,
        params_at,
        data_at,
        end,
    })
}

/// The block at `span`: its CRC checked, its data expanded.
fn read_block(
    bytes: &[u8],
    span: &Span,
    index: usize,
    crc_len: usize,
) -> Result<Block, BgcodeError> {
    let (offset, kind, end) = (span.offset, span.kind, span.end);
    if crc_len > 0 {
        let stored_crc = u32::from_le_bytes(bytes[end..end + 4].try_into().expect("4 bytes"));
        let computed = crc32fast::hash(&bytes[offset..end]);
        if stored_crc != computed {
            return Err(BgcodeError::BadCrc {
                block: index,
                offset,
                kind: kind.to_string(),
                stored: stored_crc,
                computed,
            });
        }
    }
    let payload = bytes[span.data_at..end].to_vec();
    let data = span
        .compression
        .decompress(&payload, span.uncompressed)
        .map_err(|what| BgcodeError::Decompress {
            block: index,
            offset,
            kind: kind.to_string(),
            what,
        })?;
    let block = Block {
        kind,
        compression: span.compression,
        params: bytes[span.params_at..span.data_at].to_vec(),
        payload,
        data,
        offset,
    };
    if kind == BlockKind::Gcode && block.gcode_encoding().is_none() {
        return Err(BgcodeError::UnknownEncoding {
            block: index,
            offset,
            value: block.encoding(),
        });
    }
    Ok(block)
}

/// Reads binary G-code, hands its G-code text to `f`, and writes the result
/// back into G-code blocks with the same compression and encoding, leaving
/// every other block as it was (see [`BgCode::with_gcode`]).
pub fn map_gcode(
    bytes: &[u8],
    f: impl FnOnce(&[u8]) -> Result<Vec<u8>, String>,
) -> Result<Vec<u8>, BgcodeError> {
    let bg = read_bgcode(bytes)?;
    let old = bg.gcode_blocks();
    let text = f(&joined(&old)).map_err(BgcodeError::Transform)?;
    Ok(bg.with_gcode_over(&old, &text)?.to_bytes())
}

/// The texts of blocks, one after the other.
fn joined(blocks: &[(usize, Vec<u8>)]) -> Vec<u8> {
    let mut out = Vec::with_capacity(blocks.iter().map(|(_, t)| t.len()).sum());
    for (_, t) in blocks {
        out.extend_from_slice(t);
    }
    out
}

/// The number of lines of `text`, a last line without a newline included.
fn line_count(text: &[u8]) -> usize {
    memchr::memchr_iter(b'\n', text).count() + usize::from(text.last().is_some_and(|&c| c != b'\n'))
}

/// The length of the first `n` lines of `text` (all of it when it has fewer).
fn lines_len(text: &[u8], n: usize) -> usize {
    match n.checked_sub(1) {
        None => 0,
        Some(k) => memchr::memchr_iter(b'\n', text)
            .nth(k)
            .map_or(text.len(), |i| i + 1),
    }
}

/// Splits text into lines, each with its newline.
fn lines(text: &[u8]) -> impl Iterator<Item = &[u8]> {
    text.split_inclusive(|&c| c == b'\n')
}

/// Chunks text the way libbgcode's binarizer does: a block is closed before a
/// line that would take it past [`GCODE_BLOCK_TEXT_SIZE`] bytes.
fn chunk_like_libbgcode(text: &[u8]) -> Vec<&[u8]> {
    let mut chunks = Vec::new();
    let (mut start, mut len) = (0, 0);
    for line in lines(text) {
        if len > 0 && len + line.len() > GCODE_BLOCK_TEXT_SIZE {
            chunks.push(&text[start..start + len]);
            start += len;
            len = 0;
        }
        len += line.len();
    }
    if len > 0 {
        chunks.push(&text[start..start + len]);
    }
    chunks
}

impl BgCode {
    /// The G-code blocks decoded and concatenated, in file order.
    pub fn gcode_text(&self) -> Vec<u8> {
        joined(&self.gcode_blocks())
    }

    /// Each G-code block's index in `blocks` and its decoded text, decoded on
    /// every core (MeatPack state starts afresh in every block).
    fn gcode_blocks(&self) -> Vec<(usize, Vec<u8>)> {
        let gcode: Vec<usize> = (0..self.blocks.len())
            .filter(|&i| self.blocks[i].kind == BlockKind::Gcode)
            .collect();
        let texts = crate::cores::in_order(gcode.len(), |k| self.blocks[gcode[k]].gcode_text());
        gcode
            .into_iter()
            .zip(texts)
            .filter_map(|(i, t)| Some((i, t?)))
            .collect()
    }

    /// The same file with its G-code replaced by `text`.
    ///
    /// New G-code blocks use the compression and encoding of the first
    /// original G-code block (heatshrink 12/4 with MeatPack comments, as
    /// PrusaSlicer writes, when there was none). When `text` has as many lines
    /// as the original G-code, block boundaries stay at the same lines and every
    /// block whose text is unchanged is kept byte for byte; otherwise the text is
    /// re-chunked as libbgcode does. Metadata and thumbnail blocks are untouched.
    pub fn with_gcode(&self, text: &[u8]) -> Result<BgCode, BgcodeError> {
        self.with_gcode_over(&self.gcode_blocks(), text)
    }

    /// [`BgCode::with_gcode`] given the decoded G-code blocks ([`BgCode::gcode_blocks`]).
    fn with_gcode_over(
        &self,
        old: &[(usize, Vec<u8>)],
        text: &[u8],
    ) -> Result<BgCode, BgcodeError> {
        let (compression, encoding) = old
            .first()
            .map(|&(i, _)| {
                let b = &self.blocks[i];
                (b.compression, b.gcode_encoding().expect("G-code block"))
            })
            .unwrap_or((Compression::Heatshrink12_4, GcodeEncoding::MeatPackComments));

        let old_counts: Vec<usize> = old.iter().map(|(_, t)| line_count(t)).collect();
        let chunks: Vec<&[u8]> = if old_counts.iter().sum::<usize>() == line_count(text) {
            let mut rest = text;
            old_counts
                .iter()
                .map(|&n| {
                    let (head, tail) = rest.split_at(lines_len(rest, n));
                    rest = tail;
                    head
                })
                .collect()
        } else {
            chunk_like_libbgcode(text)
        };
        // Blocks are encoded independently: on every core, in order.
        let new_gcode: Vec<Block> = crate::cores::in_order(chunks.len(), |k| match old.get(k) {
            Some((i, t)) if t.as_slice() == chunks[k] => self.blocks[*i].clone(),
            _ => Block::gcode(chunks[k], compression, encoding),
        });

        // G-code blocks go where the first one was; other blocks keep their order.
        let first = old.first().map_or(self.blocks.len(), |&(i, _)| i);
        let mut blocks: Vec<Block> = self.blocks[..first].to_vec();
        blocks.extend(new_gcode);
        blocks.extend(
            self.blocks[first..]
                .iter()
                .filter(|b| b.kind != BlockKind::Gcode)
                .cloned(),
        );
        Ok(BgCode {
            version: self.version,
            checksum: self.checksum,
            blocks,
        })
    }

    /// The `key=value` pairs of the first metadata block of `kind`, in order.
    /// In binary G-code the slicer's configuration (`z_offset`,
    /// `use_relative_e_distances`, `gcode_flavor`, …) lives in the slicer
    /// metadata block, not in `; key = value` comments of the G-code.
    pub fn metadata(&self, kind: BlockKind) -> Vec<(String, String)> {
        self.blocks
            .iter()
            .find(|b| {
                b.kind == kind && b.kind != BlockKind::Gcode && b.kind != BlockKind::Thumbnail
            })
            .map(|b| {
                ascii::ini_pairs(b)
                    .into_iter()
                    .map(|(k, v)| {
                        (
                            String::from_utf8_lossy(k).into_owned(),
                            String::from_utf8_lossy(v).into_owned(),
                        )
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(
            10 + self
                .blocks
                .iter()
                .map(|b| b.payload.len() + 24)
                .sum::<usize>(),
        );
        out.extend(MAGIC);
        out.extend(self.version.to_le_bytes());
        out.extend(
            match self.checksum {
                ChecksumType::None => 0u16,
                ChecksumType::Crc32 => 1u16,
            }
            .to_le_bytes(),
        );
        for b in &self.blocks {
            b.write(self.checksum, &mut out);
        }
        out
    }

    /// The text libbgcode's `from_binary_to_ascii` prints for this file:
    /// metadata as `; key = value` comments, thumbnails in base64, G-code with
    /// blank and empty-comment lines removed.
    pub fn to_ascii(&self) -> Vec<u8> {
        ascii::render(self)
    }

    /// One line per block: index, offset, type, compression, encoding, sizes.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "version {} checksum {:?} blocks {}\n",
            self.version,
            self.checksum,
            self.blocks.len()
        );
        for (i, b) in self.blocks.iter().enumerate() {
            let extra = match b.thumbnail_size() {
                Some((w, h)) => format!(" {w}x{h}"),
                None => String::new(),
            };
            s.push_str(&format!(
                "{i:>3} @{:<6} {:<16} {:<15} enc {}{extra} data {} stored {}\n",
                b.offset,
                b.kind.to_string(),
                b.compression.to_string(),
                b.encoding(),
                b.data.len(),
                b.payload.len()
            ));
        }
        s
    }
}

mod ascii;
