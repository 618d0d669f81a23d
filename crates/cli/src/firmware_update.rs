//! `tessera firmware update IMAGE` and `tessera firmware pack`.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use tessera_host::fleet::update::{
    UpdateError, UpdateOptions, UpdateProgress, UpdateReport, pack_image, synthetic_body,
};
use tessera_protocol::FirmwareVersion;
use tessera_protocol::image::TESSERA_G431_HARDWARE_ID;

use crate::host_bus::BusArgs;
use crate::interrupt;

/// `tessera firmware update` options.
#[derive(Debug, Args)]
pub(crate) struct UpdateArgs {
    /// The image (`.tsfw`: 64-byte Tessera header + application binary).
    pub(crate) image: String,
    /// Buses and layout.
    #[command(flatten)]
    pub(crate) bus: BusArgs,
    /// Update nodes that already run this version.
    #[arg(long)]
    pub(crate) force: bool,
    /// Leave the nodes in the bootloader after verification.
    #[arg(long)]
    pub(crate) no_boot: bool,
}

/// `tessera firmware pack` options.
#[derive(Debug, Args)]
pub(crate) struct PackArgs {
    /// Application binary (raw, starting with its vector table); `synthetic:N` makes a
    /// deterministic N-byte test body.
    pub(crate) body: String,
    /// Version `major.minor.patch` (major and minor 0-255, patch 0-65535).
    #[arg(long, value_parser = parse_version)]
    pub(crate) version: FirmwareVersion,
    /// Hardware id, hexadecimal (default: the Tessera STM32G431 board's).
    #[arg(long, default_value_t = HardwareId(TESSERA_G431_HARDWARE_ID), value_parser = hardware_id)]
    pub(crate) hardware_id: HardwareId,
    /// Output file.
    #[arg(short, long)]
    pub(crate) output: String,
}

struct Bars {
    bars: Vec<ProgressBar>,
}

impl UpdateProgress for Bars {
    fn stage(&self, segment: u16, stage: &str) {
        if let Some(b) = self.bars.get(usize::from(segment)) {
            b.set_message(stage.to_owned());
        }
    }
    fn chunks(&self, segment: u16, sent: u64, total: u64) {
        if let Some(b) = self.bars.get(usize::from(segment)) {
            b.set_length(total);
            b.set_position(sent);
        }
    }
}

/// Runs `tessera firmware update`.
pub(crate) fn update(a: UpdateArgs) -> Result<()> {
    let image = std::fs::read(&a.image).with_context(|| format!("reading {}", a.image))?;
    // A signal ends the update between batches, then stops every segment
    // (`crate::interrupt`); a later run resumes.
    let section = interrupt::stoppable("firmware update");
    let (_sim, mut fp) = a.bus.open(false)?;
    interrupt::watch(&mut fp);
    interrupt::stop_if_requested(&mut fp)?;
    let multi = MultiProgress::new();
    let style = ProgressStyle::with_template("seg {prefix:>2} [{bar:40}] {pos}/{len} chunks {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    let shown = fp.fleet.len().min(48);
    let bars = (0..fp.fleet.len())
        .map(|i| {
            let b = if i < shown {
                multi.add(ProgressBar::new(1))
            } else {
                ProgressBar::hidden()
            };
            b.set_style(style.clone());
            b.set_prefix(i.to_string());
            b
        })
        .collect();
    let opts = UpdateOptions {
        force: a.force,
        boot: !a.no_boot,
        abort: Some(interrupt::flag()),
        ..UpdateOptions::default()
    };
    let progress = Bars { bars };
    let result = fp.update_firmware(&image, &opts, &progress);
    for b in &progress.bars {
        b.finish();
    }
    let stopped = interrupt::stop_if_requested(&mut fp);
    drop(section);
    match result {
        Ok(rep) => {
            print_report(&rep);
            stopped?;
            outcome(&rep)
        }
        Err(UpdateError::Interrupted {
            chunks_sent,
            report,
        }) => {
            print_report(&report);
            let why = format!(
                "update interrupted after {chunks_sent} chunks; run the same update again to \
                 resume (the nodes keep what they received)"
            );
            Err(match stopped {
                Err(i) => anyhow::Error::new(i).context(why),
                Ok(()) => anyhow::anyhow!(why),
            })
        }
        Err(e) => Err(e.into()),
    }
}

/// Prints the per-segment table and every failed node.
fn print_report(rep: &UpdateReport) {
    println!(
        "image {} bytes ({} chunks), version {}, session {}",
        rep.image_len,
        rep.chunks,
        rep.version.map_or("?".into(), |v| v.to_string()),
        rep.session
    );
    println!(
        "{:>4} {:>6} {:>9} {:>9} {:>7} {:>9} {:>7} {:>9} {:>7}",
        "seg", "nodes", "verified", "up2date", "failed", "chunks", "rounds", "stream s", "total s"
    );
    for s in &rep.segments {
        println!(
            "{:>4} {:>6} {:>9} {:>9} {:>7} {:>9} {:>7} {:>9.3} {:>7.3}",
            s.segment,
            s.nodes,
            s.verified.len(),
            s.up_to_date.len(),
            s.failed.len(),
            s.chunks_sent,
            s.rounds,
            s.stream_s,
            s.elapsed_s
        );
    }
    println!(
        "bus time {:.3} s (segments in parallel); raw limit per segment {:.3} s; {} of {} nodes \
         verified (updated or already up to date), {} failed",
        rep.elapsed_s(),
        rep.raw_limit_s,
        rep.verified(),
        rep.segments.iter().map(|s| s.nodes).sum::<usize>(),
        rep.failed()
    );
    let failed: Vec<(u16, &(tessera_protocol::NodeId, String))> = rep
        .segments
        .iter()
        .flat_map(|s| s.failed.iter().map(move |f| (s.segment, f)))
        .collect();
    for (seg, (n, why)) in failed.iter().take(40) {
        println!("  failed s{seg}.{n}: {why}");
    }
    if failed.len() > 40 {
        println!("  ... {} more", failed.len() - 40);
    }
}

/// An error if any node failed, saying whether every failed node still runs an application.
fn outcome(rep: &UpdateReport) -> Result<()> {
    if rep.failed() > 0 {
        let stranded = rep.stranded();
        bail!(
            "{} node(s) not updated (listed above, each with where it ended); {}",
            rep.failed(),
            if stranded == 0 {
                "every one of them runs its previous application".to_owned()
            } else {
                format!("{stranded} of them are not known to run an application")
            }
        );
    }
    Ok(())
}

/// `--version`: `major.minor.patch` as the image header stores it.
fn parse_version(s: &str) -> Result<FirmwareVersion, String> {
    let p: Vec<&str> = s.trim().split('.').collect();
    if p.len() != 3 {
        return Err(format!("version `{s}` is not major.minor.patch"));
    }
    let n = |x: &str, max: u16| {
        x.parse::<u16>()
            .ok()
            .filter(|v| *v <= max)
            .ok_or_else(|| format!("version `{s}`: `{x}` is not a number 0-{max}"))
    };
    let (ma, mi, pa) = (n(p[0], 255)?, n(p[1], 255)?, n(p[2], u16::MAX)?);
    // Lossless: major and minor were checked to be at most 255.
    Ok(FirmwareVersion::new(ma as u8, mi as u8, pa))
}

/// A board's hardware id as `--hardware-id` reads and shows it (`0x` and four hexadecimal digits): the default is
/// `tessera_protocol`'s, the one place it is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct HardwareId(pub(crate) u16);

impl std::fmt::Display for HardwareId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#06x}", self.0)
    }
}

/// `--hardware-id`: a 16-bit id, hexadecimal with or without `0x`.
fn hardware_id(s: &str) -> Result<HardwareId, String> {
    let t = s.trim();
    let digits = t
        .strip_prefix("0x")
        .or_else(|| t.strip_prefix("0X"))
        .unwrap_or(t);
    u16::from_str_radix(digits, 16)
        .map(HardwareId)
        .map_err(|_| {
            format!(
                "hardware id `{s}` is not a 16-bit hexadecimal number (e.g. {})",
                HardwareId(TESSERA_G431_HARDWARE_ID)
            )
        })
}

/// The body of `synthetic:N`: N deterministic bytes, at most the chip's whole flash (a larger
/// image could never be installed, and the length is what a typo inflates).
fn synthetic(n: &str) -> Result<Vec<u8>> {
    let flash = tessera_firmware::layout::FLASH_SIZE as usize;
    let len: usize = n
        .trim()
        .parse()
        .map_err(|_| anyhow::anyhow!("synthetic length `{n}` is not a whole number of bytes"))?;
    if len == 0 || len > flash {
        bail!(
            "synthetic length {len}: an application body is 1 to {flash} bytes (the STM32G431's \
             whole flash)"
        );
    }
    Ok(synthetic_body(len, 1))
}

/// Runs `tessera firmware pack`.
pub(crate) fn pack(a: PackArgs) -> Result<()> {
    let body = match a.body.strip_prefix("synthetic:") {
        Some(n) => synthetic(n)?,
        None => std::fs::read(&a.body).with_context(|| format!("reading {}", a.body))?,
    };
    let img = pack_image(&body, a.hardware_id.0, a.version);
    std::fs::write(&a.output, &img).with_context(|| format!("writing {}", a.output))?;
    println!(
        "wrote {} ({} bytes, {} chunks)",
        a.output,
        img.len(),
        img.len().div_ceil(8)
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_hardware_id_reads_back_as_the_protocols() {
        // clap shows the default with `Display` and parses it with `hardware_id`: the two
        // must agree, or the default would silently be another board's id.
        let default = HardwareId(TESSERA_G431_HARDWARE_ID);
        assert_eq!(HardwareId(0x00ab).to_string(), "0x00ab");
        assert_eq!(hardware_id(&default.to_string()), Ok(default));
        assert_eq!(hardware_id("1234"), Ok(HardwareId(0x1234)));
        assert!(hardware_id("0x10000").is_err());
    }
}
