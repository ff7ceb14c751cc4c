//! Replay a DCA1000 `.bin` capture as the DCA1000's raw UDP data stream (sequence number,
//! byte count, payload), paced at a frame rate, for trying `source = "dca1000_udp"` without
//! the hardware:
//!
//! ```text
//! cargo run -p egoradar-capture --example dca1000_udp_send -- FILE.bin FRAME_BYTES FPS [DEST]
//! ```
//!
//! `DEST` defaults to `127.0.0.1:4098`.

use std::io::Read;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

use egoradar_capture::dca1000_udp::{encode_packet, DATA_PORT, MAX_PAYLOAD};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: dca1000_udp_send FILE.bin FRAME_BYTES FPS [DEST]".into());
    }
    let frame_bytes: usize = args[1].parse()?;
    let fps: f64 = args[2].parse()?;
    if frame_bytes == 0 || !fps.is_finite() || fps <= 0.0 {
        return Err("FRAME_BYTES and FPS must be positive".into());
    }
    let dest = args
        .get(3)
        .cloned()
        .unwrap_or_else(|| format!("127.0.0.1:{DATA_PORT}"));
    let mut file = std::io::BufReader::new(std::fs::File::open(&args[0])?);
    let socket = UdpSocket::bind("0.0.0.0:0")?;
    let (mut seq, mut sent) = (1u32, 0u64);
    let mut frame = vec![0u8; frame_bytes];
    let mut datagram = Vec::with_capacity(MAX_PAYLOAD + 10);
    let start = Instant::now();
    let mut k = 0u64;
    loop {
        let n = read_full(&mut file, &mut frame)?;
        if n == 0 {
            break;
        }
        let due = start + Duration::from_secs_f64(k as f64 / fps);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        for chunk in frame[..n].chunks(MAX_PAYLOAD) {
            datagram.clear();
            encode_packet(seq, sent, chunk, &mut datagram);
            socket.send_to(&datagram, &dest)?;
            seq = seq.wrapping_add(1);
            sent += chunk.len() as u64;
        }
        k += 1;
    }
    println!(
        "sent {k} frames, {sent} bytes, {} packets to {dest}",
        seq - 1
    );
    Ok(())
}

fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..])? {
            0 => break,
            m => n += m,
        }
    }
    Ok(n)
}
