//! `tessera protocol ...`: inspect the CAN protocol, export it for standard tools, decode logs.

mod sample;

use std::io::{BufRead, Write};
use std::ops::RangeInclusive;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use tessera_host::transport::candump as candump_log;
use tessera_host::transport::pcap::PcapWriter;
use tessera_protocol::{
    Address, COMMANDS, Id, Origin, Runs, candump, dbc, decode, timing, wireshark,
};

/// Protocol tools.
#[derive(Subcommand)]
pub(crate) enum ProtocolCmd {
    /// Write a DBC file describing every message and signal (cantools, SavvyCAN, CANalyzer).
    ///
    /// By default the file is for a masked look-up: one address, sequence 0, every reply code
    /// (cantools: `load_file(path, frame_id_mask=0x1FE0000F)`). With `--addresses` it lists
    /// every identifier of those addresses exactly, for tools that match exact identifiers.
    Dbc {
        /// Output file (default: standard output).
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Address of the masked file, e.g. m0.b0.p0.
        #[arg(long, default_value = "m0.b0.p0", conflicts_with = "addresses")]
        address: String,
        /// Exact file: these addresses, comma-separated (m3.b1.p7, m3.b1, m3, segment,
        /// unassigned), every sequence number of `--seq` and every reply code.
        #[arg(long, value_delimiter = ',')]
        addresses: Vec<String>,
        /// Sequence numbers of an exact file: N or FIRST-LAST within 0-63.
        #[arg(long, default_value = "0-63", requires = "addresses")]
        seq: String,
    },
    /// Decode `candump -L` lines (from a file, or standard input) into readable messages.
    Decode {
        /// Log file; standard input when absent.
        file: Option<PathBuf>,
        /// Exit with an error if any line is not a valid Tessera frame.
        #[arg(long)]
        strict: bool,
    },
    /// Write a Wireshark dissector (Lua) generated from the same tables as the DBC:
    /// `wireshark -X lua_script:tessera.lua capture.pcap`.
    Wireshark {
        /// Output file (default: standard output).
        #[arg(short, long)]
        out: Option<PathBuf>,
    },
    /// Convert a `candump -L` log into a pcap capture (LINKTYPE_CAN_SOCKETCAN) for Wireshark
    /// and tshark; lines that are not candump -L are skipped with a note.
    Pcap {
        /// Log file; standard input when absent.
        file: Option<PathBuf>,
        /// Capture file to write.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Record a short twin-module session with every kind of Tessera traffic (requests to a
    /// node, a board and the segment, replies, refusals, bootloader traffic, firmware chunks)
    /// as a `candump -L` log, to try the standard tools on.
    Sample {
        /// Log file to write.
        #[arg(short, long)]
        out: PathBuf,
        /// Unix time of bus-time zero, seconds (default: the wall clock at the start).
        #[arg(long, value_parser = crate::slcan::unix_seconds_us)]
        epoch: Option<u64>,
    },
    /// Print the command table (code, name, flags, description) as Markdown.
    Commands,
    /// Explain one identifier (hexadecimal, e.g. 0C8A4C10).
    Id {
        /// 29-bit identifier in hex.
        id: String,
    },
    /// Exact bit length and bus time of one frame given as ID#DATA (candump form).
    FrameTime {
        /// Frame, e.g. 02800010#0102030405060708.
        frame: String,
        /// Bit rate, bit/s.
        #[arg(long, default_value_t = timing::BITRATE)]
        bitrate: u32,
    },
}

pub(crate) fn run(cmd: ProtocolCmd) -> Result<()> {
    match cmd {
        ProtocolCmd::Dbc {
            out,
            address,
            addresses,
            seq,
        } => {
            let text = dbc_text(&address, &addresses, &seq)?;
            write_output(out.as_deref(), &text)
        }
        ProtocolCmd::Decode { file, strict } => {
            let reader = open_log(file.as_deref())?;
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            let c = decode_log(reader, &mut out, &mut std::io::stderr())?;
            out.flush()?;
            eprintln!(
                "{} messages decoded, {} error frames, {} lines skipped",
                c.messages, c.error_frames, c.skipped
            );
            if strict && c.skipped > 0 {
                bail!("{} lines could not be decoded (--strict)", c.skipped);
            }
            Ok(())
        }
        ProtocolCmd::Wireshark { out } => {
            let mut text = String::new();
            wireshark::write_dissector(&mut text).context("formatting the dissector")?;
            write_output(out.as_deref(), &text)
        }
        ProtocolCmd::Pcap { file, out } => {
            let f = std::fs::File::create(&out)
                .with_context(|| format!("creating {}", out.display()))?;
            let mut w = PcapWriter::new(std::io::BufWriter::new(f))?;
            let skipped = convert_to_pcap(open_log(file.as_deref())?, &mut w)?;
            let packets = w.packets;
            w.finish()
                .with_context(|| format!("writing {}", out.display()))?;
            eprintln!(
                "{packets} frames written to {}, {skipped} lines skipped",
                out.display()
            );
            Ok(())
        }
        ProtocolCmd::Sample { out, epoch } => {
            let f = std::fs::File::create(&out)
                .with_context(|| format!("creating {}", out.display()))?;
            let frames = sample::record(std::io::BufWriter::new(f), epoch)?;
            eprintln!(
                "{frames} frames of a twin module recorded in {}",
                out.display()
            );
            Ok(())
        }
        ProtocolCmd::Commands => {
            print!("{}", command_table());
            Ok(())
        }
        ProtocolCmd::Id { id } => {
            let raw = u32::from_str_radix(id.trim_start_matches("0x"), 16)
                .with_context(|| format!("{id:?} is not hexadecimal"))?;
            match Id::from_raw(raw) {
                Ok(Id::Routed(h)) => println!(
                    "{raw:08X}: command {} ({:#04x}), {:?}, address {}, seq {}, reply {:?}",
                    h.command,
                    h.command as u8,
                    h.direction,
                    h.address,
                    h.seq.get(),
                    h.reply
                ),
                Ok(Id::Bulk(b)) => println!(
                    "{raw:08X}: update_data session {} chunk {} (image offset {})",
                    b.session,
                    b.chunk,
                    u32::from(b.chunk) * 8
                ),
                Err(e) => bail!("{raw:08X}: {e}"),
            }
            Ok(())
        }
        ProtocolCmd::FrameTime { frame, bitrate } => {
            if bitrate == 0 {
                bail!("--bitrate must be positive");
            }
            let line = format!("(0.000000) x {frame}");
            let f = candump::parse_line(&line)
                .map_err(|e| anyhow::anyhow!("{frame:?}: {e}"))?
                .frame;
            let b = timing::frame_bits(&f);
            println!(
                "{f}: {} bits unstuffed + {} stuff bits = {} on the wire, {} with interframe space; {:.3} us at {} bit/s (worst case for {} bytes: {} bits)",
                b.unstuffed,
                b.stuff,
                b.frame(),
                b.with_interframe(),
                b.duration_ns(bitrate) as f64 / 1000.0,
                bitrate,
                f.len(),
                timing::worst_case_bits(f.len()) + timing::INTERFRAME_BITS
            );
            Ok(())
        }
    }
}

fn parse_address(flag: &str, text: &str) -> Result<Address> {
    text.trim().parse().map_err(|e| {
        anyhow::anyhow!(
            "{flag} {text:?}: {e} (use m<0-11>.b<0-2>.p<0-20>, m<m>.b<b>, m<m>, segment or unassigned)"
        )
    })
}

/// `N` or `FIRST-LAST`, within the 6-bit sequence field.
fn parse_seq_range(text: &str) -> Result<RangeInclusive<u8>> {
    let num = |s: &str| -> Result<u8> {
        let v: u8 = s
            .trim()
            .parse()
            .with_context(|| format!("--seq {text:?}: {s:?} is not a number"))?;
        if v > 63 {
            bail!("--seq {text:?}: sequence numbers are 0-63 (6 bits)");
        }
        Ok(v)
    };
    let (a, b) = match text.split_once('-') {
        Some((a, b)) => (num(a)?, num(b)?),
        None => (num(text)?, num(text)?),
    };
    if a > b {
        bail!("--seq {text:?}: the first number is above the last");
    }
    Ok(a..=b)
}

fn dbc_text(address: &str, addresses: &[String], seq: &str) -> Result<String> {
    let mut text = String::new();
    if addresses.is_empty() {
        let a = parse_address("--address", address)?;
        dbc::write_dbc(&mut text, a).context("formatting the DBC file")?;
    } else {
        let list = addresses
            .iter()
            .map(|a| parse_address("--addresses", a))
            .collect::<Result<Vec<_>>>()?;
        let opts = dbc::DbcOptions {
            addresses: &list,
            seqs: parse_seq_range(seq)?,
        };
        dbc::write_dbc_with(&mut text, &opts).context("formatting the DBC file")?;
    }
    Ok(text)
}

/// Writes `text` to `path`, or to standard output.
fn write_output(path: Option<&std::path::Path>, text: &str) -> Result<()> {
    match path {
        Some(path) => {
            std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
        }
        None => Ok(std::io::stdout().write_all(text.as_bytes())?),
    }
}

fn open_log(file: Option<&std::path::Path>) -> Result<Box<dyn BufRead>> {
    Ok(match file {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).with_context(|| format!("opening {}", p.display()))?,
        )),
        None => Box::new(std::io::BufReader::new(std::io::stdin())),
    })
}

/// Calls `f` with each candump -L line's number and bytes (blank lines and `#` comments
/// skipped), reading bytes so that a non-UTF-8 byte spoils only its own line.
fn for_each_line(
    mut reader: impl BufRead,
    mut f: impl FnMut(usize, &[u8]) -> Result<()>,
) -> Result<()> {
    let mut buf = Vec::new();
    for n in 1.. {
        buf.clear();
        if reader
            .read_until(b'\n', &mut buf)
            .with_context(|| format!("reading line {n}"))?
            == 0
        {
            break;
        }
        let text = buf.trim_ascii();
        if !text.is_empty() && !text.starts_with(b"#") {
            f(n, text)?;
        }
    }
    Ok(())
}

/// Writes every frame of a log to `w`; returns the number of lines skipped (each noted on
/// standard error).
fn convert_to_pcap(reader: impl BufRead, w: &mut PcapWriter<impl Write>) -> Result<usize> {
    let mut skipped = 0;
    for_each_line(reader, |n, text| {
        match candump_log::parse(text) {
            Ok(r) => w.write(&r)?,
            Err(e) => {
                skipped += 1;
                eprintln!("line {n}: skipped, {e}: {}", String::from_utf8_lossy(text));
            }
        }
        Ok(())
    })?;
    Ok(skipped)
}

/// What `tessera protocol decode` found in a log.
#[derive(Debug, Default, PartialEq, Eq)]
struct DecodeCounts {
    /// Tessera messages decoded.
    messages: usize,
    /// Error frames (shown, with their classes).
    error_frames: usize,
    /// Lines skipped with a note: not candump -L, other traffic, or frames that are not Tessera
    /// messages.
    skipped: usize,
}

/// Decodes a `candump -L` log read as bytes: messages and error frames to `out`, one note per
/// skipped line to `notes`.
fn decode_log(
    reader: impl BufRead,
    out: &mut impl Write,
    notes: &mut impl Write,
) -> Result<DecodeCounts> {
    let mut counts = DecodeCounts::default();
    for_each_line(reader, |n, text| {
        let record = match candump_log::parse(text) {
            Ok(r) => r,
            Err(e) => {
                counts.skipped += 1;
                let shown = String::from_utf8_lossy(text);
                writeln!(notes, "line {n}: skipped, {e}: {shown}")?;
                return Ok(());
            }
        };
        let stamp = format!(
            "({}.{:06}) {}",
            record.time_us / 1_000_000,
            record.time_us % 1_000_000,
            record.interface
        );
        if let candump_log::Body::Error { class, .. } = &record.body {
            counts.error_frames += 1;
            let names = candump_log::error_class_names(*class).join(", ");
            writeln!(out, "{stamp} error frame, class {class:#05x} ({names})")?;
            return Ok(());
        }
        let decoded = record
            .tessera_frame()
            .map_err(|e| e.to_string())
            .and_then(|f| decode(&f).map_err(|e| format!("{f}: {e}")));
        match decoded {
            Ok(msg) => {
                counts.messages += 1;
                writeln!(out, "{stamp} {msg}")?;
            }
            Err(e) => {
                counts.skipped += 1;
                writeln!(notes, "line {n}: skipped, {e}")?;
            }
        }
        Ok(())
    })?;
    Ok(counts)
}

/// The command table as Markdown.
pub(crate) fn command_table() -> String {
    let mut s = String::from(
        "| code | command | from | runs in | group | replies | moves | description |\n|---|---|---|---|---|---|---|---|\n",
    );
    for c in COMMANDS {
        let yes = |b: bool| if b { "yes" } else { "-" };
        s += &format!(
            "| 0x{:02X} | `{}` | {} | {} | {} | {} | {} | {} |\n",
            c.code as u8,
            c.name,
            match c.origin {
                Origin::Host => "host",
                Origin::Node => "node",
            },
            match c.runs {
                Runs::Application => "app",
                Runs::Bootloader => "boot",
                Runs::Both => "both",
            },
            yes(c.broadcast),
            yes(c.replies),
            yes(c.moves),
            c.code.doc()
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_lists_every_command() {
        let t = command_table();
        assert_eq!(t.lines().count(), COMMANDS.len() + 2);
        assert!(t.contains("`stop`"));
    }

    #[test]
    fn decode_skips_bad_lines_with_a_note_each() {
        let log: &[u8] = b"(1.000000) can0 00000000#\n(1.5) can0 123#00 R\nnot a line\n\
            (1.6) can\xff0 00000000# T\n(1.7) can0 20000040#0000000000000000\n\
            (1.8) can0 0C8A4C10#\xfe\n(1.9) can0 1FFFFFFF#00\n";
        let (mut out, mut notes) = (Vec::new(), Vec::new());
        let c = decode_log(log, &mut out, &mut notes).unwrap();
        assert_eq!(
            c,
            DecodeCounts {
                messages: 2,
                error_frames: 1,
                skipped: 4
            }
        );
        let notes = String::from_utf8(notes).unwrap();
        assert_eq!(notes.lines().count(), 4, "{notes}");
        for n in [2, 3, 6, 7] {
            assert!(notes.contains(&format!("line {n}: skipped")), "{notes}");
        }
        let out = String::from_utf8(out).unwrap();
        assert!(
            out.contains("(1.600000) can\u{fffd}0 host -> m0.b0.p0 stop"),
            "{out}"
        );
        assert!(out.contains("error frame, class 0x040 (bus off)"), "{out}");
    }
}
