//! A local consumer of a running egoradar: subscribe to the pose topics and print each pose as
//! it arrives, woken by iceoryx2 events (no polling). A wheelchair controller would do the
//! same and feed `odom` poses (smooth, every frame) to its controller and `map` poses (after
//! loop closure) to its planner.
//!
//!   cargo run --release --example pose_listener -- <domain> [sensor]
//!
//! The domain of a running pipeline is printed by `egoradar topics list`.

use egoradar_node::{Domain, TopicSubscriber};
use egoradar_types::msg::{flag_names, FLAG_INVALID, FRAME_MAP};
use egoradar_types::topics::{Odometry, Trajectory};
use iceoryx2::prelude::*;
use std::time::Duration;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let domain = Domain::new(
        &args
            .next()
            .unwrap_or_else(|| egoradar_node::DEFAULT_DOMAIN.into()),
    )?;
    let sensor = args.next().unwrap_or_else(|| "radar0".into());
    let node = domain.node("pose_listener")?;
    let poses = TopicSubscriber::<Trajectory>::open_existing(&node, &sensor)?;
    let steps = TopicSubscriber::<Odometry>::open_existing(&node, &sensor)?;

    let waitset = WaitSetBuilder::new().create::<ipc::Service>()?;
    let _poses_guard = waitset.attach_notification(poses.listener())?;
    let _steps_guard = waitset.attach_notification(steps.listener())?;
    while !poses.finished() {
        waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_secs(1),
        )?;
        poses.drain(|h, p| {
            if let Some(last) = p.last() {
                let frame = if h.frame == FRAME_MAP { "map" } else { "odom" };
                // How old the pose is: now minus when its radar frame was captured.
                let age_ms =
                    egoradar_node::now_ns().saturating_sub(h.stream.capture_ns) as f64 * 1e-6;
                println!(
                    "{frame:4} t={:.3} x={:.3} y={:.3} yaw={:.2}° age={age_ms:.1} ms",
                    last.stamp_ns as f64 * 1e-9,
                    last.x_m,
                    last.y_m,
                    last.yaw_rad.to_degrees()
                );
            }
            Ok(())
        })?;
        // A step the matcher could not measure (constant-velocity fallback) is flagged: a
        // controller should widen its uncertainty rather than trust it.
        steps.drain(|h, _| {
            if h.stream.flags & FLAG_INVALID != 0 {
                println!(
                    "step at t={:.3} flagged {:?}",
                    h.stream.stamp_ns as f64 * 1e-9,
                    flag_names(h.stream.flags)
                );
            }
            Ok(())
        })?;
    }
    Ok(())
}
