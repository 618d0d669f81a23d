//! `tessera fvc bench`: pixels -> per-robot positions on a full focal plane, time per stage.

use std::time::Instant;
use tessera_twin::bench::process_cpu_s;

use anyhow::bail;
use clap::Args;
use tessera_metrology::Image;
use tessera_metrology::fits::{FitsFormat, decode_fits, encode_fits};
use tessera_metrology::pipeline::{MeasureConfig, MeasureRequest, measure};
use tessera_metrology::scene::{SceneConfig, fiducial_points, random_scene};

use super::{CameraOpts, LayoutOpts, camera_for, drifted, load_layout, summary};
use crate::args;

/// Arguments of `tessera fvc bench`.
#[derive(Args)]
pub(crate) struct BenchArgs {
    #[command(flatten)]
    pub(super) layout: LayoutOpts,
    /// Measurement repetitions.
    #[arg(long, default_value_t = 5, value_parser = args::positive_count::<usize>)]
    repeat: usize,
    /// Scene and noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Peak resident memory of this process (Linux `VmHWM`), MB.
fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub(super) fn bench(a: BenchArgs) -> anyhow::Result<()> {
    let layout = load_layout(&a.layout)?;
    let nominal = camera_for(&layout, &CameraOpts::default())?;
    let scene = random_scene(&layout, &SceneConfig::default(), a.seed)?;
    let t = Instant::now();
    let image =
        drifted(&nominal).render(&scene.lit_fibres_mm(), &fiducial_points(&layout), a.seed)?;
    let render_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let bytes = encode_fits(&image, FitsFormat::UInt16)?;
    let encode_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let image: Image = decode_fits(&bytes)?;
    let decode_s = t.elapsed().as_secs_f64();
    drop(bytes);
    let rss_before = peak_rss_mb();
    let request =
        MeasureRequest::from_layout(&layout, Some(&scene.targets), Some(&scene.commanded))?;
    let mut runs = Vec::with_capacity(a.repeat);
    let mut cpu = Vec::with_capacity(a.repeat);
    let mut last = None;
    for _ in 0..a.repeat {
        let c0 = process_cpu_s();
        let m = measure(&image, &nominal, &request, &MeasureConfig::default())?;
        if let (Some(c0), Some(c1)) = (c0, process_cpu_s()) {
            cpu.push(c1 - c0);
        }
        runs.push(m.timings);
        last = Some(m);
    }
    cpu.sort_by(f64::total_cmp);
    let Some(m) = last else { bail!("no run") };
    let mut err = Vec::new();
    for r in &m.robots {
        if let Some(p) = r.position_mm {
            let t = scene.truth[r.robot];
            err.push((p[0] - t.x_mm).powi(2) + (p[1] - t.y_mm).powi(2));
        }
    }
    let rms_um = (err.iter().sum::<f64>() / err.len().max(1) as f64).sqrt() * 1e3;
    let med = |f: fn(&tessera_metrology::pipeline::StageTimings) -> f64| {
        let mut v: Vec<f64> = runs.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2], v[0])
    };
    println!(
        "fvc bench: layout {} ({} robots, {} fiducials), image {} x {} px ({:.0} MB f32), {} threads",
        layout.name,
        layout.robots.len(),
        layout.fiducials.len(),
        image.width(),
        image.height(),
        image.memory_bytes() as f64 / 1e6,
        rayon_threads()
    );
    println!(
        "  render {render_s:.2} s, FITS encode {encode_s:.2} s, decode {decode_s:.2} s (16-bit, {:.0} MB)",
        (image.width() * image.height() * 2) as f64 / 1e6
    );
    println!("  measure, median (min) of {} runs:", a.repeat);
    for (name, f) in [
        (
            "background",
            (|t: &tessera_metrology::pipeline::StageTimings| t.background_s) as fn(&_) -> f64,
        ),
        ("detection", |t| t.detection_s),
        ("centroids", |t| t.centroids_s),
        ("fiducials+transform", |t| t.transform_s),
        ("matching+IK", |t| t.matching_s),
        ("total", |t| t.total_s),
    ] {
        let (m, lo) = med(f);
        println!("    {name:<20} {:8.1} ms ({:.1})", m * 1e3, lo * 1e3);
    }
    if let Some(c) = cpu.get(cpu.len() / 2) {
        println!(
            "    {:<20} {:8.1} ms (process CPU time, all threads; wall time on an idle machine ~ CPU / threads)",
            "CPU",
            c * 1e3
        );
    }
    if let Ok(load) = std::fs::read_to_string("/proc/loadavg") {
        println!(
            "  load average during the run: {}",
            load.split_whitespace()
                .take(3)
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    println!("  {}", summary(&m, &layout).replace('\n', "\n  "));
    println!(
        "  position error vs truth: {rms_um:.2} um RMS (2-D) over {} robots",
        err.len()
    );
    let fitted: Vec<usize> = m
        .spots
        .iter()
        .map(|s| s.spot.fit_iterations)
        .filter(|i| *i > 0)
        .collect();
    println!(
        "  LM iterations per fit: mean {:.2}, max {}",
        fitted.iter().sum::<usize>() as f64 / fitted.len().max(1) as f64,
        fitted.iter().max().unwrap_or(&0)
    );
    println!(
        "  peak RSS: {:.0} MB before measuring (image + render buffers), {:.0} MB after",
        rss_before.unwrap_or(f64::NAN),
        peak_rss_mb().unwrap_or(f64::NAN)
    );
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
