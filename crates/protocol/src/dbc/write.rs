//! The DBC text: messages, signals with exact ranges, comments, value tables.

use core::fmt::{self, Write};
use core::ops::RangeInclusive;

use super::{
    BULK_ENTRIES, DBC_MASK, Entry, MESSAGE_ID_MASK, Mux, Signal, Values, bulk_entries, entries_for,
};
use crate::id::{Address, Direction, NodeId};

/// What a DBC file covers.
#[derive(Debug, Clone)]
pub struct DbcOptions<'a> {
    /// Addresses baked into the identifiers (requests to each; replies and reports from each
    /// node, and discovery answers from the unassigned nodes).
    pub addresses: &'a [Address],
    /// Sequence numbers baked into the identifiers (0-63).
    pub seqs: RangeInclusive<u8>,
}

impl DbcOptions<'_> {
    /// One address and sequence 0 only: the masked file (names without suffixes).
    pub fn masked(address: &[Address; 1]) -> DbcOptions<'_> {
        DbcOptions {
            addresses: address,
            seqs: 0..=0,
        }
    }

    /// Whether message names carry the address and sequence (needed to keep them unique).
    pub fn qualified(&self) -> bool {
        self.addresses.len() > 1 || self.seqs.start() != self.seqs.end()
    }

    /// Calls `f` with every identifier the file describes, in file order.
    pub fn entries(&self, f: &mut impl FnMut(Entry) -> fmt::Result) -> fmt::Result {
        for &a in self.addresses {
            for s in self.seqs.clone().filter(|s| *s <= 63) {
                entries_for(a, s, f)?;
            }
        }
        bulk_entries(f)
    }
}

/// Writes the masked DBC file for `address` (see the module documentation).
pub fn write_dbc(out: &mut impl Write, address: Address) -> fmt::Result {
    write_dbc_with(out, &DbcOptions::masked(&[address]))
}

/// Writes a DBC file covering `opts`.
pub fn write_dbc_with(out: &mut impl Write, opts: &DbcOptions<'_>) -> fmt::Result {
    out.write_str(
        "VERSION \"tessera-protocol\"\n\n\nNS_ :\n\tCM_\n\tBA_DEF_\n\tBA_\n\tVAL_\n\tBA_DEF_DEF_\n\n\
         BS_:\n\nBU_: Host Node\n\n",
    )?;
    let qualified = opts.qualified();
    opts.entries(&mut |e| write_message(out, &e, qualified))?;
    write_file_comment(out, opts)?;
    if !qualified {
        // One comment per message only in the small file: an exact file repeats each command
        // hundreds of times.
        opts.entries(&mut |e| {
            write!(out, "CM_ BO_ {} \"", e.id() | 0x8000_0000)?;
            for c in e.message.command.doc().chars().filter(|c| *c != '"') {
                out.write_char(c)?;
            }
            out.write_str("\";\n")
        })?;
    }
    // Every message is extended; the default says so once (Vector tools read the attribute,
    // cantools and canmatrix also bit 31 of the BO_ identifier).
    out.write_str("BA_DEF_ BO_ \"VFrameFormat\" ENUM \"StandardCAN\",\"ExtendedCAN\";\n")?;
    out.write_str("BA_DEF_DEF_ \"VFrameFormat\" \"ExtendedCAN\";\n")?;
    opts.entries(&mut |e| {
        for s in e.signals.iter().filter(|s| s.values != Values::None) {
            write!(out, "VAL_ {} {}", e.id() | 0x8000_0000, s.name)?;
            value_table(s.values, out)?;
            out.write_str(" ;\n")?;
        }
        Ok(())
    })
}

fn write_message(out: &mut impl Write, e: &Entry, qualified: bool) -> fmt::Result {
    let (sender, receiver) = match e.message.direction {
        Direction::ToNode => ("Host", "Node"),
        Direction::ToHost => ("Node", "Host"),
    };
    write!(out, "BO_ {} ", e.id() | 0x8000_0000)?;
    e.name(qualified, out)?;
    writeln!(out, ": {} {}", e.dlc, sender)?;
    for s in e.signals {
        write_signal(out, s, receiver)?;
    }
    out.write_str("\n")
}

fn write_signal(out: &mut impl Write, s: &Signal, receiver: &str) -> fmt::Result {
    write!(out, " SG_ {}", s.name)?;
    match s.mux {
        Mux::Plain => {}
        Mux::Switch => out.write_str(" M")?,
        Mux::Case(k) => write!(out, " m{k}")?,
    }
    let (lo, hi) = raw_range(s);
    write!(
        out,
        " : {}|{}@1{} ({},0) [",
        s.start,
        s.len,
        if s.signed { '-' } else { '+' },
        s.factor
    )?;
    write_scaled(out, lo, s.factor)?;
    out.write_char('|')?;
    write_scaled(out, hi, s.factor)?;
    writeln!(out, "] \"{}\" {}", s.unit, receiver)
}

fn write_file_comment(out: &mut impl Write, opts: &DbcOptions<'_>) -> fmt::Result {
    out.write_str("CM_ \"Tessera CAN protocol. Identifiers here carry ")?;
    if let [a] = opts.addresses {
        write!(out, "address {a}")?;
    } else {
        write!(out, "{} addresses", opts.addresses.len())?;
    }
    writeln!(
        out,
        ", sequence {}-{} and every reply code: command and direction are bits 28..21 (mask \
         0x{MESSAGE_ID_MASK:08X}), address bits 20..10, sequence 9..4, reply code 3..0; a masked \
         look-up keeps 0x{DBC_MASK:08X}. update_data uses bits 20..16 for the session and 15..0 \
         for the chunk index (chunks 0-{} of session 0 here).\";",
        opts.seqs.start(),
        opts.seqs.end(),
        BULK_ENTRIES - 1
    )
}

/// The raw range of a signal, exactly (64-bit fields included).
fn raw_range(s: &Signal) -> (i128, i128) {
    let bits = u32::from(s.len.min(64));
    if s.signed {
        let half = 1i128 << bits.saturating_sub(1);
        (-half, half - 1)
    } else {
        (0, (1i128 << bits) - 1)
    }
}

/// Writes `raw x factor` exactly, in decimal: the factor's shortest decimal form (`0.0005`) is
/// taken as the intended value, so no product is rounded through binary floating point.
fn write_scaled(out: &mut impl Write, raw: i128, factor: f64) -> fmt::Result {
    let mut digits = Digits::default();
    write!(digits, "{factor}")?;
    let (mantissa, decimals) = digits.decimal().ok_or(fmt::Error)?;
    let value = raw.checked_mul(mantissa).ok_or(fmt::Error)?;
    let scale = 10i128.checked_pow(decimals).ok_or(fmt::Error)?;
    let (int, mut frac) = (value / scale, (value % scale).unsigned_abs());
    if value < 0 && int == 0 {
        out.write_char('-')?;
    }
    write!(out, "{int}")?;
    if frac != 0 {
        let mut width = decimals as usize;
        while frac % 10 == 0 {
            frac /= 10;
            width -= 1;
        }
        write!(out, ".{frac:0width$}")?;
    }
    Ok(())
}

/// A factor's decimal text (`1`, `0.0005`), parsed back into mantissa and decimal places.
#[derive(Default)]
struct Digits {
    mantissa: i128,
    decimals: u32,
    seen_point: bool,
    bad: bool,
}

impl Digits {
    fn decimal(&self) -> Option<(i128, u32)> {
        (!self.bad).then_some((self.mantissa, self.decimals))
    }
}

impl Write for Digits {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            match c {
                '.' if !self.seen_point => self.seen_point = true,
                '0'..='9' => {
                    let d = i128::from(c as u8 - b'0');
                    match self.mantissa.checked_mul(10).and_then(|m| m.checked_add(d)) {
                        Some(m) => self.mantissa = m,
                        None => self.bad = true,
                    }
                    if self.seen_point {
                        self.decimals += 1;
                    }
                }
                _ => self.bad = true,
            }
        }
        Ok(())
    }
}

fn value_table(v: Values, out: &mut impl Write) -> fmt::Result {
    super::for_each_value(v, &mut |k, name| write!(out, " {k} \"{name}\""))
}

/// The default address of the masked file: node m0.b0.p0.
pub const DEFAULT_ADDRESS: Address = match NodeId::new(0, 0, 0) {
    Ok(n) => Address::Node(n),
    Err(_) => Address::Segment,
};

#[cfg(test)]
mod tests {
    use super::*;
    use std::string::String;

    fn scaled(raw: i128, factor: f64) -> String {
        let mut s = String::new();
        write_scaled(&mut s, raw, factor).unwrap();
        s
    }

    #[test]
    fn ranges_are_exact() {
        assert_eq!(scaled((1i128 << 64) - 1, 1.0), "18446744073709551615");
        assert_eq!(scaled(-(1i128 << 31), 0.0005), "-1073741.824");
        assert_eq!(scaled((1i128 << 31) - 1, 0.0005), "1073741.8235");
        assert_eq!(scaled(65535, 0.01), "655.35");
        assert_eq!(scaled(-1, 0.0005), "-0.0005");
        assert_eq!(scaled(0, 0.1), "0");
        assert_eq!(scaled(4000, 0.0005), "2");
    }
}
