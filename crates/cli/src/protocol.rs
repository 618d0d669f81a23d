//! `tessera protocol ...`: inspect the CAN protocol, export it for standard tools, decode logs.

use std::io::{BufRead, Write};
use std::ops::RangeInclusive;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use tessera_protocol::{Address, COMMANDS, Id, Origin, Runs, candump, dbc, decode, timing};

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
            let reader: Box<dyn BufRead> = match &file {
                Some(p) => Box::new(std::io::BufReader::new(
                    std::fs::File::open(p).with_context(|| format!("opening {}", p.display()))?,
                )),
                None => Box::new(std::io::BufReader::new(std::io::stdin())),
            };
            decode_log(reader, strict)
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

fn decode_log(reader: impl BufRead, strict: bool) -> Result<()> {
    let (mut good, mut bad) = (0usize, 0usize);
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for (n, line) in reader.lines().enumerate() {
        let line = line.with_context(|| format!("reading line {}", n + 1))?;
        if line.trim().is_empty() || line.trim_start().starts_with('#') {
            continue;
        }
        match candump::parse_line(&line) {
            Ok(l) => match decode(&l.frame) {
                Ok(msg) => {
                    good += 1;
                    writeln!(out, "({}.{:06}) {} {}", l.secs, l.micros, l.interface, msg)?;
                }
                Err(e) => {
                    bad += 1;
                    writeln!(out, "line {}: {}: {e}", n + 1, l.frame)?;
                }
            },
            Err(e) => {
                bad += 1;
                writeln!(out, "line {}: {e}: {line}", n + 1)?;
            }
        }
    }
    out.flush()?;
    eprintln!("{good} messages decoded, {bad} lines not Tessera frames");
    if strict && bad > 0 {
        bail!("{bad} lines could not be decoded");
    }
    Ok(())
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
    fn decode_reports_bad_lines() {
        let log = "(1.000000) can0 00000000#\n(1.5) can0 123#00\nnot a line\n";
        assert!(decode_log(std::io::Cursor::new(log), false).is_ok());
        assert!(decode_log(std::io::Cursor::new(log), true).is_err());
    }
}
