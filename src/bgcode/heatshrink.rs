//! Heatshrink (LZSS) as used by binary G-code: compression 2 is window 2^11,
//! lookahead 2^4; compression 3 is window 2^12, lookahead 2^4.
//!
//! Written here rather than taken from the `heatshrink` crate (0.2.0, measured in
//! a probe on `libbgcode_mini_cube_ps2.8.1.bgcode`): that crate's decoder needs
//! an output buffer one byte longer than the data, and its encoder searches every
//! window position per byte (O(n·W·L)) and ignores the zero-filled window that
//! the C encoder starts with, so it diverges from libbgcode's bytes whenever the
//! data contains zero bytes (MeatPack packs "00" into 0x00). This encoder makes
//! the same choices as the C library — the nearest of the longest matches, a
//! match only when it beats a literal — so unchanged data compresses to the same
//! bytes libbgcode wrote.

/// A heatshrink parameter pair (log2 window size, log2 lookahead size).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Params {
    pub window_bits: u8,
    pub lookahead_bits: u8,
}

/// Why heatshrink data could not be expanded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum DecodeError {
    /// The stream expands to more bytes than the block header promised.
    TooLong { expected: usize },
    /// The stream ended before the promised number of bytes.
    TooShort { expected: usize, got: usize },
}

/// Expands `input` to exactly `expected` bytes.
pub(crate) fn decompress(input: &[u8], p: Params, expected: usize) -> Result<Vec<u8>, DecodeError> {
    // A back-reference of 17 bits yields at most 16 bytes, so the data bounds
    // the output; a damaged size field must not make us reserve gigabytes.
    let mut out: Vec<u8> = Vec::with_capacity(expected.min(input.len() * 8 + 16));
    let mut bits = BitReader::new(input);
    while let Some(tag) = bits.take(1) {
        if tag == 1 {
            let Some(byte) = bits.take(8) else { break };
            if out.len() == expected {
                return Err(DecodeError::TooLong { expected });
            }
            out.push(byte as u8);
        } else {
            let Some(index) = bits.take(p.window_bits) else {
                break;
            };
            let Some(count) = bits.take(p.lookahead_bits) else {
                break;
            };
            let distance = index as usize + 1;
            let count = count as usize + 1;
            if out.len() + count > expected {
                return Err(DecodeError::TooLong { expected });
            }
            for _ in 0..count {
                // The C decoder's window starts zero-filled, so references
                // before the start of the data read zeros.
                let b = if distance > out.len() {
                    0
                } else {
                    out[out.len() - distance]
                };
                out.push(b);
            }
        }
    }
    if out.len() != expected {
        return Err(DecodeError::TooShort {
            expected,
            got: out.len(),
        });
    }
    Ok(out)
}

/// Compresses `input` exactly as the reference C encoder does.
pub(crate) fn compress(input: &[u8], p: Params) -> Vec<u8> {
    let window = 1usize << p.window_bits;
    let max_len = 1usize << p.lookahead_bits;
    // A back-reference costs 1 + window + lookahead bits; it is only used when
    // it covers more bytes than that many bits divided by 8.
    let break_even = (1 + p.window_bits as usize + p.lookahead_bits as usize) / 8;
    // Work on the virtual stream the C encoder sees: `window` zero bytes, then the input.
    // 8 bytes of padding past the end let the match loop compare words.
    let mut v = vec![0u8; window];
    v.extend_from_slice(input);
    let total = v.len();
    v.extend_from_slice(&[0u8; 8]);
    let word = |i: usize| u64::from_le_bytes(v[i..i + 8].try_into().expect("8 bytes"));
    // The length of the common prefix of v[a..] and v[b..], at most `limit` (≤ 16).
    let common = |a: usize, b: usize, limit: usize| -> usize {
        let mut len = 0;
        while len < limit {
            let diff = word(a + len) ^ word(b + len);
            if diff != 0 {
                return (len + (diff.trailing_zeros() / 8) as usize).min(limit);
            }
            len += 8;
        }
        limit
    };

    // Hash chains over 3-byte prefixes: a match worth taking is at least
    // break_even + 1 >= 3 bytes long, so every such candidate shares the first 3
    // bytes, and walking the chain newest-first finds the nearest longest one.
    const HASH_BITS: u32 = 16;
    const NONE: u32 = u32::MAX;
    let key = |i: usize| -> usize {
        let k = (v[i] as u32) << 16 | (v[i + 1] as u32) << 8 | v[i + 2] as u32;
        (k.wrapping_mul(2_654_435_761) >> (32 - HASH_BITS)) as usize
    };
    let mut head = vec![NONE; 1 << HASH_BITS];
    let mut prev = vec![NONE; total];
    let mut inserted = 0usize;

    let mut w = BitWriter::default();
    let mut s = window;
    while s < total {
        let limit = max_len.min(total - s);
        // Make every position before s findable.
        while inserted < s {
            if inserted + 2 < total {
                let h = key(inserted);
                prev[inserted] = head[h];
                head[h] = inserted as u32;
            }
            inserted += 1;
        }
        let mut best_len = 0usize;
        let mut best_pos = 0usize;
        if limit > break_even {
            let mut q = head[key(s)];
            while q != NONE && q as usize + window >= s {
                let qu = q as usize;
                // Only a candidate that also matches at `best_len` can be
                // longer than the best so far (zlib's test): skipping the
                // others changes no choice.
                if best_len > 0 && v[qu + best_len] != v[s + best_len] {
                    q = prev[qu];
                    continue;
                }
                let len = common(qu, s, limit);
                if len > best_len {
                    best_len = len;
                    best_pos = qu;
                    if len == limit {
                        break;
                    }
                }
                q = prev[qu];
            }
        }
        if best_len > break_even {
            w.push(0, 1);
            w.push((s - best_pos - 1) as u32, p.window_bits);
            w.push((best_len - 1) as u32, p.lookahead_bits);
            s += best_len;
        } else {
            w.push(1, 1);
            w.push(v[s] as u32, 8);
            s += 1;
        }
    }
    w.finish()
}

struct BitReader<'a> {
    data: &'a [u8],
    /// The next byte of `data` to load into `acc`.
    next: usize,
    /// Loaded bits, the next one at bit `n - 1`.
    acc: u64,
    n: u32,
}

impl<'a> BitReader<'a> {
    fn new(data: &'a [u8]) -> Self {
        BitReader {
            data,
            next: 0,
            acc: 0,
            n: 0,
        }
    }

    /// The next `n` bits (at most 24), most significant first, or None at the
    /// end of the data.
    fn take(&mut self, n: u8) -> Option<u32> {
        let n = n as u32;
        while self.n < n {
            let &byte = self.data.get(self.next)?;
            self.next += 1;
            self.acc = (self.acc << 8) | byte as u64;
            self.n += 8;
        }
        self.n -= n;
        Some(((self.acc >> self.n) & ((1 << n) - 1)) as u32)
    }
}

#[derive(Default)]
struct BitWriter {
    out: Vec<u8>,
    /// Bits not yet written, the last pushed in the lowest bits.
    acc: u64,
    n: u32,
}

impl BitWriter {
    /// Appends the low `bits` bits of `value` (at most 24), most significant first.
    fn push(&mut self, value: u32, bits: u8) {
        let bits = bits as u32;
        self.acc = (self.acc << bits) | (value as u64 & ((1 << bits) - 1));
        self.n += bits;
        while self.n >= 8 {
            self.n -= 8;
            self.out.push((self.acc >> self.n) as u8);
        }
    }

    fn finish(mut self) -> Vec<u8> {
        if self.n > 0 {
            self.out.push((self.acc << (8 - self.n)) as u8);
        }
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P11: Params = Params {
        window_bits: 11,
        lookahead_bits: 4,
    };
    const P12: Params = Params {
        window_bits: 12,
        lookahead_bits: 4,
    };

    #[test]
    fn round_trips_text_and_binary() {
        let mut data = b"G1 X10.5 Y20.25 E0.1234\nG1 X11.5 Y20.25 E0.2345\n".repeat(50);
        data.extend((0..=255u8).cycle().take(5000));
        data.extend([0u8; 300]);
        for p in [P11, P12] {
            let c = compress(&data, p);
            assert!(c.len() < data.len());
            assert_eq!(decompress(&c, p, data.len()).unwrap(), data);
        }
    }

    #[test]
    fn leading_zeros_use_the_zero_window() {
        // The C encoder references its zero-filled window for leading zeros:
        // one 17-bit back-reference (16 bytes) instead of 16 literals.
        let data = [0u8; 16];
        let c = compress(&data, P12);
        assert_eq!(c.len(), 3);
        assert_eq!(decompress(&c, P12, 16).unwrap(), data);
    }

    #[test]
    fn empty_and_tiny_inputs() {
        for data in [&b""[..], b"a", b"ab", b"abc"] {
            let c = compress(data, P11);
            assert_eq!(decompress(&c, P11, data.len()).unwrap(), data);
        }
    }

    #[test]
    fn length_mismatches_are_errors() {
        let c = compress(b"hello hello hello", P11);
        assert_eq!(
            decompress(&c, P11, 5),
            Err(DecodeError::TooLong { expected: 5 })
        );
        assert!(matches!(
            decompress(&c, P11, 100),
            Err(DecodeError::TooShort { expected: 100, .. })
        ));
    }

    proptest::proptest! {
        #[test]
        fn any_bytes_round_trip(data in proptest::collection::vec(0u8..8, 0..3000), big in proptest::bool::ANY) {
            // A small alphabet makes long matches, zeros and window wrap-around likely.
            let p = if big { P12 } else { P11 };
            let c = compress(&data, p);
            proptest::prop_assert_eq!(decompress(&c, p, data.len()).unwrap(), data);
        }
    }
}
