//! Recorder throughput on simulated cubes: 200 noisy int16 cubes of 1.5 MiB each, written
//! synchronously with zstd 1, zstd 3, lz4 and no compression, and once through the writer
//! thread. Budget: ~15 MB/s (10 Hz cubes) on one core.
//!
//! cargo run --release -p egoradar-recorder --example recorder_throughput [-- DIR]

use egoradar_recorder::*;
use egoradar_types::msg::{ComplexI16, CubeHeader, StreamHeader};
use egoradar_types::topics::Cube;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

const CUBES: u64 = 200;
/// 256 samples x 128 chirps x 12 virtual channels would be 1.5 MiB of complex int16.
const SAMPLES: usize = 1536 * 1024 / 4;
/// Distinct cubes cycled through: 8 x 1.5 MiB is far beyond zstd's window at these levels,
/// so repeats cannot be matched and compression stays as poor as on live data.
const POOL: usize = 8;

struct XorShift(u64);
impl XorShift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// Roughly Gaussian, unit variance (sum of four uniforms).
    fn gauss(&mut self) -> f32 {
        let v = self.next();
        let s: u32 = (0..4).map(|i| ((v >> (16 * i)) & 0xffff) as u32).sum();
        (s as f32 / 65535.0 - 2.0) * 1.732
    }
}

/// Beat tones of a few scatterers plus thermal noise of ~40 LSB, quantised to int16.
fn simulated_cube(seed: u64) -> Vec<ComplexI16> {
    let mut rng = XorShift(seed | 1);
    let tones: Vec<(f32, f32)> = (0..6)
        .map(|_| {
            (
                (rng.next() % 1000) as f32 / 1000.0 * 0.8,
                200.0 + (rng.next() % 2000) as f32,
            )
        })
        .collect();
    (0..SAMPLES)
        .map(|i| {
            let n = (i % 256) as f32;
            let (mut re, mut im) = (0.0f32, 0.0f32);
            for &(f, a) in &tones {
                let ph = std::f32::consts::TAU * f * n + (i / 256) as f32 * 0.01;
                re += a * ph.cos();
                im += a * ph.sin();
            }
            let q = |x: f32| x.clamp(-32768.0, 32767.0) as i16;
            ComplexI16::new(q(re + 40.0 * rng.gauss()), q(im + 40.0 * rng.gauss()))
        })
        .collect()
}

fn header(seq: u64) -> CubeHeader {
    CubeHeader {
        stream: StreamHeader {
            seq,
            stamp_ns: seq * 100_000_000,
            capture_ns: 0,
            flags: 0,
            count: SAMPLES as u32,
        },
        n_samples: 256,
        n_loops: 128,
        n_tx: 3,
        n_rx: 4,
        ..Default::default()
    }
}

fn run(
    dir: &Path,
    label: &str,
    cfg: RecorderConfig,
    pool: &[Vec<ComplexI16>],
    threaded: bool,
) -> Result<(), RecorderError> {
    let dir = dir.join(label.replace(' ', "_"));
    let spec = ChannelSpec::for_topic::<Cube>("radar0");
    let start = Instant::now();
    let mut input = 0u64;
    let files = if threaded {
        let mut t = RecorderThread::spawn(&dir, cfg, BTreeMap::new(), 16)?;
        let ch = t.add_channel(&spec)?;
        for seq in 0..CUBES {
            let h = header(seq);
            let (hb, eb) = (
                header_bytes::<Cube>(&h)?,
                element_bytes::<Cube>(&pool[seq as usize % POOL])?,
            );
            input += (hb.len() + eb.len()) as u64;
            t.write_blocking(ch, seq, h.stream.stamp_ns, h.stream.stamp_ns, hb, eb)?;
        }
        t.finish()?
    } else {
        let mut r = Recorder::create(&dir, cfg, BTreeMap::new())?;
        let ch = r.add_channel(&spec)?;
        for seq in 0..CUBES {
            let h = header(seq);
            let (hb, eb) = (
                header_bytes::<Cube>(&h)?,
                element_bytes::<Cube>(&pool[seq as usize % POOL])?,
            );
            input += (hb.len() + eb.len()) as u64;
            r.write(ch, seq, h.stream.stamp_ns, h.stream.stamp_ns, hb, eb)?;
        }
        r.finish()?
    };
    let secs = start.elapsed().as_secs_f64();
    let output: u64 = files
        .iter()
        .map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0))
        .sum();
    let mbps = input as f64 / 1e6 / secs;
    println!(
        "{label:<22} {mbps:8.1} MB/s  {:5.2}x realtime at 10 Hz  ratio {:.3}  ({:.0} MB in {secs:.2} s)",
        mbps / 15.7,
        output as f64 / input as f64,
        input as f64 / 1e6,
    );
    Ok(())
}

fn main() -> Result<(), RecorderError> {
    let keep = std::env::args().nth(1);
    let tmp = std::env::temp_dir().join(format!("egoradar_throughput_{}", std::process::id()));
    let dir = keep.as_deref().map(Path::new).unwrap_or(&tmp).to_owned();
    println!(
        "{CUBES} cubes of {:.2} MiB into {}",
        (SAMPLES * 4) as f64 / 1048576.0,
        dir.display()
    );
    let t0 = Instant::now();
    let pool: Vec<_> = (0..POOL as u64)
        .map(|i| simulated_cube(0x9e37_79b9 + i))
        .collect();
    println!(
        "(simulated {POOL} distinct cubes in {:.2} s)",
        t0.elapsed().as_secs_f64()
    );
    let base = RecorderConfig::default();
    let zstd = |level| RecorderConfig {
        compression: Compression::Zstd,
        zstd_level: level,
        ..base.clone()
    };
    // Baseline first: the cost of the copy, the framing and the disk alone.
    run(
        &dir,
        "none",
        RecorderConfig {
            compression: Compression::None,
            ..base.clone()
        },
        &pool,
        false,
    )?;
    run(
        &dir,
        "lz4",
        RecorderConfig {
            compression: Compression::Lz4,
            ..base.clone()
        },
        &pool,
        false,
    )?;
    run(&dir, "zstd 1", zstd(1), &pool, false)?;
    run(&dir, "zstd 3", zstd(3), &pool, false)?;
    run(&dir, "zstd 3, writer thread", zstd(3), &pool, true)?;
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    Ok(())
}
