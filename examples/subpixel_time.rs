//! Time of the matcher's sub-pixel stage on one real pair
//! (docs/decisions/201-subpixel-stage.md, "Cost").
//!
//! `IMAGES A B [SIZE] [REPEATS] [OUT]`: matches images A and B (names under IMAGES)
//! at SIZE px (default 1440, the default pipeline options), converts both originals to
//! the stage's 8-bit grey, then runs `refine_pair_subpixel` REPEATS times (default 5)
//! on copies of the decoded points and prints the stage's counts and the wall and CPU
//! seconds of each run. With OUT it writes the refined points, one `ax ay bx by` line per match
//! with the `f32` bits in hex, to compare two builds bit for bit.
//!
//! Usage: `cargo run --release --example subpixel_time -- IMAGES 0000.jpg 0001.jpg`.
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use tiepoint::matcher::device::{self, Device};
use tiepoint::matcher::features::{Extractor, ImageSource};
use tiepoint::matcher::network::xfeat::XFeat;
use tiepoint::matcher::network::StateDict;
use tiepoint::matcher::options::PipelineOptions;
use tiepoint::matcher::pair::match_pair;
use tiepoint::matcher::subpixel::{refine_pair_subpixel, to_gray8, PairPoints, SubpixelOptions};

/// User and system CPU seconds of this process, all threads (`/proc/self/stat`, in
/// clock ticks of 1/100 s): wall time on a shared machine swings with its load.
fn cpu_seconds() -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat")?;
    // The fields after the command name's closing parenthesis; utime, stime are 14, 15.
    let rest = stat.rsplit_once(')').context("/proc/self/stat")?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    Ok(ticks / 100.0)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        anyhow::bail!("usage: subpixel_time IMAGES A B [SIZE] [REPEATS] [OUT]");
    }
    let folder = PathBuf::from(&args[0]);
    let size: u32 = args.get(3).map_or(Ok(1440), |s| s.parse())?;
    let repeats: usize = args.get(4).map_or(Ok(5), |s| s.parse())?;
    let sources: Vec<ImageSource> = args[1..3]
        .iter()
        .map(|n| ImageSource {
            name: n.clone(),
            path: folder.join(n),
        })
        .collect();
    for s in &sources {
        anyhow::ensure!(s.path.is_file(), "{} is not a file", s.path.display());
    }
    let weights = tiepoint::matcher::weights_path::resolve_weights(None)?;
    let state_dict = StateDict::load(&weights)?;
    let net = XFeat::from_state_dict(&state_dict)?;
    let device = device::open(Device::Cpu, net, &state_dict)?;
    let extractor = Extractor::new(device.backend(), sources, None);
    let started = Instant::now();
    let pair = match_pair(
        &extractor,
        0,
        1,
        &PipelineOptions::with_max_image_size(size),
    )?;
    println!(
        "{} matches in {:.2} s",
        pair.points_a.len(),
        started.elapsed().as_secs_f64()
    );
    let started = Instant::now();
    let image_a = to_gray8(&extractor.decode(0)?);
    let image_b = to_gray8(&extractor.decode(1)?);
    println!(
        "decoded and converted both originals in {:.2} s",
        started.elapsed().as_secs_f64()
    );
    let options = SubpixelOptions::default();
    let mut refined = (Vec::new(), Vec::new());
    for run in 0..repeats {
        let mut points_a = pair.points_a.clone();
        let mut points_b = pair.points_b.clone();
        let started = Instant::now();
        let cpu_started = cpu_seconds()?;
        let stats = refine_pair_subpixel(
            PairPoints {
                points_a: &mut points_a,
                points_b: &mut points_b,
                anchor_a: &pair.anchor_a,
                ratio_a: pair.ratio_a,
                ratio_b: pair.ratio_b,
            },
            &image_a,
            &image_b,
            &options,
        );
        println!(
            "run {run}: {:.3} s wall, {:.2} s CPU, {stats:?}",
            started.elapsed().as_secs_f64(),
            cpu_seconds()? - cpu_started
        );
        refined = (points_a, points_b);
    }
    if let Some(out) = args.get(5) {
        let mut file =
            std::io::BufWriter::new(std::fs::File::create(out).with_context(|| out.clone())?);
        for (a, b) in refined.0.iter().zip(&refined.1) {
            writeln!(
                file,
                "{:08x} {:08x} {:08x} {:08x}",
                a[0].to_bits(),
                a[1].to_bits(),
                b[0].to_bits(),
                b[1].to_bits()
            )?;
        }
        file.flush()?;
    }
    Ok(())
}
