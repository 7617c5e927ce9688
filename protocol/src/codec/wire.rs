//! The primitive encodings: a `Writer` that appends little-endian values to a buffer and a
//! `Reader` that takes them back, bounds-checked, naming the field on every error.

use super::error::DecodeError;

/// Appends primitives to a byte buffer, little-endian, no padding.
pub(crate) struct Writer<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> Writer<'a> {
    /// A writer appending to `buf`.
    pub(crate) fn new(buf: &'a mut Vec<u8>) -> Self {
        Self { buf }
    }

    /// Bytes written to the underlying buffer so far (including what was there before).
    pub(crate) fn len(&self) -> usize {
        self.buf.len()
    }

    /// Overwrites 4 bytes at `at` with `v` (to patch a length written as a placeholder).
    pub(crate) fn patch_u32(&mut self, at: usize, v: u32) {
        if let Some(slot) = self.buf.get_mut(at..at + 4) {
            slot.copy_from_slice(&v.to_le_bytes());
        }
    }

    pub(crate) fn bytes(&mut self, b: &[u8]) {
        self.buf.extend_from_slice(b);
    }

    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub(crate) fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }

    pub(crate) fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }

    pub(crate) fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }

    pub(crate) fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }

    pub(crate) fn f64s(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    pub(crate) fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    /// An option flag: 0 for `None`, 1 for `Some` (the value follows, written by the caller).
    pub(crate) fn flag<T>(&mut self, v: &Option<T>) {
        self.u8(u8::from(v.is_some()));
    }

    /// `Option<[f64; N]>`: flag, then the values when present.
    pub(crate) fn opt_f64s<const N: usize>(&mut self, v: &Option<[f64; N]>) {
        self.flag(v);
        if let Some(v) = v {
            self.f64s(v);
        }
    }
}

/// Takes primitives from a byte slice; never reads past its end and never panics.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Offset and field of every `f64` read, to test NaN refusal on each of them.
    #[cfg(test)]
    pub(crate) f64_trace: Vec<(usize, &'static str)>,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `buf`.
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self {
            buf,
            pos: 0,
            #[cfg(test)]
            f64_trace: Vec::new(),
        }
    }

    /// Bytes consumed so far.
    pub(crate) fn pos(&self) -> usize {
        self.pos
    }

    /// Bytes left.
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    /// The next `n` bytes, or `Truncated` naming `field`.
    pub(crate) fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
        let available = self.remaining();
        let buf: &'a [u8] = self.buf;
        match buf.get(self.pos..).and_then(|rest| rest.get(..n)) {
            Some(b) => {
                self.pos += n;
                Ok(b)
            }
            None => Err(DecodeError::Truncated {
                needed: n,
                available,
                field,
            }),
        }
    }

    /// The next `N` bytes as an array.
    pub(crate) fn array<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[u8; N], DecodeError> {
        let b = self.take(N, field)?;
        let mut out = [0u8; N];
        out.copy_from_slice(b);
        Ok(out)
    }

    pub(crate) fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }

    pub(crate) fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }

    pub(crate) fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub(crate) fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    /// A finite `f64`; NaN and ±inf are refused with `NonFinite`.
    pub(crate) fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        #[cfg(test)]
        self.f64_trace.push((self.pos, field));
        let v = f64::from_le_bytes(self.array(field)?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(DecodeError::NonFinite { field })
        }
    }

    /// `N` finite `f64` values.
    pub(crate) fn f64s<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[f64; N], DecodeError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }

    /// A bool byte: 0 or 1, anything else is `InvalidBool`.
    pub(crate) fn bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(DecodeError::InvalidBool { field, value }),
        }
    }

    /// An option flag: 0 or 1, anything else is `InvalidTag`.
    pub(crate) fn flag(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            tag => Err(DecodeError::InvalidTag { field, tag }),
        }
    }

    /// `Option<[f64; N]>`: flag, then the values when present.
    pub(crate) fn opt_f64s<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<Option<[f64; N]>, DecodeError> {
        if self.flag(field)? {
            Ok(Some(self.f64s(field)?))
        } else {
            Ok(None)
        }
    }

    /// `len` bytes of UTF-8.
    pub(crate) fn str(&mut self, len: usize, field: &'static str) -> Result<&'a str, DecodeError> {
        let b = self.take(len, field)?;
        std::str::from_utf8(b).map_err(|_| DecodeError::InvalidUtf8 { field })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn primitives_round_trip() {
        let mut buf = Vec::new();
        let mut w = Writer::new(&mut buf);
        w.u8(7);
        w.u16(0x0102);
        w.u32(0x0304_0506);
        w.u64(u64::MAX - 1);
        w.f64(-1.5);
        w.bool(true);
        w.opt_f64s(&Some([1.0, 2.0]));
        w.opt_f64s::<2>(&None);
        assert_eq!(&buf[1..3], &[0x02, 0x01]);
        let mut r = Reader::new(&buf);
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.u16("b").unwrap(), 0x0102);
        assert_eq!(r.u32("c").unwrap(), 0x0304_0506);
        assert_eq!(r.u64("d").unwrap(), u64::MAX - 1);
        assert_eq!(r.f64("e").unwrap(), -1.5);
        assert!(r.bool("f").unwrap());
        assert_eq!(r.opt_f64s::<2>("g").unwrap(), Some([1.0, 2.0]));
        assert_eq!(r.opt_f64s::<2>("h").unwrap(), None);
        assert_eq!(r.remaining(), 0);
        assert_eq!(
            r.u8("i"),
            Err(DecodeError::Truncated {
                needed: 1,
                available: 0,
                field: "i"
            })
        );
    }

    #[test]
    fn take_huge_length_does_not_panic() {
        let buf = [1u8, 2, 3];
        let mut r = Reader::new(&buf);
        assert!(r.take(usize::MAX, "x").is_err());
        assert_eq!(r.take(3, "y").unwrap(), &buf);
    }

    #[test]
    fn bad_bool_and_flag() {
        let buf = [2u8, 2];
        let mut r = Reader::new(&buf);
        assert_eq!(
            r.bool("b"),
            Err(DecodeError::InvalidBool {
                field: "b",
                value: 2
            })
        );
        assert_eq!(
            r.flag("o"),
            Err(DecodeError::InvalidTag { field: "o", tag: 2 })
        );
    }
}
