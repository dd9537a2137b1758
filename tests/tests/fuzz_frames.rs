//! A million arbitrary frames through the cycle, as they would arrive from shared memory
//! (wire struct → pipeline): NaN, infinities, huge values, duplicates, collinear points,
//! wrong counts, random masks, seq going backwards, stamps in the future or too old, and
//! raw random bit patterns. Nothing panics, every command is finite and within the limits,
//! and a rejected frame is never reported as `ok`.

use ipc_types::FeatureFrame;
use rand::rngs::StdRng;
use rand::{Rng, RngCore, SeedableRng};
use servod::config::VisibilitySection;
use servod::cycle::frame::Frame;
use servod::cycle::pipeline::Pipeline;
use servod::cycle::status::StatusCode;
use servod::cycle::wire::frame_from_wire;
use servod_sim::world::{Camera, Imperfections};
use servod_truth::{adaptive, config, config_file, random_scene, SIZE};

const FRAMES: u64 = 1_000_000;

fn corrupt(rng: &mut StdRng, w: &mut FeatureFrame, seq: &mut u64, now: u64) {
    let n = w.point_count as usize;
    match rng.random_range(0..16) {
        0 => {
            // Raw bits everywhere.
            w.seq = rng.next_u64();
            w.capture_stamp_ns = rng.next_u64();
            w.publish_stamp_ns = rng.next_u64();
            w.valid_mask = rng.next_u64();
            w.point_count = rng.next_u32();
            for p in w.points.iter_mut() {
                *p = [f64::from_bits(rng.next_u64()), f64::from_bits(rng.next_u64())];
            }
        }
        1 => w.points[rng.random_range(0..n)][rng.random_range(0..2)] = f64::NAN,
        2 => w.points[rng.random_range(0..n)][0] = if rng.random() { f64::INFINITY } else { f64::NEG_INFINITY },
        3 => w.points[rng.random_range(0..n)] = [1e300, -1e300],
        4 => {
            let p = w.points[0];
            w.points[..n].fill(p); // all duplicates
        }
        5 => {
            for (i, p) in w.points[..n].iter_mut().enumerate() {
                *p = [100.0 + 10.0 * i as f64, 50.0 + 5.0 * i as f64]; // collinear
            }
        }
        6 => w.point_count = rng.random_range(0..200),
        7 => w.valid_mask = rng.next_u64(),
        8 => w.valid_mask &= 0b111,                               // too few
        9 => w.valid_mask &= !1,                                  // reference point missing
        10 => w.seq = seq.saturating_sub(rng.random_range(0..5)), // backwards or repeated
        11 => w.capture_stamp_ns = now + rng.random_range(2_000_000..10_000_000_000), // future
        12 => w.capture_stamp_ns = now.saturating_sub(rng.random_range(200_000_000..5_000_000_000)), // too old
        13 => {
            // tiny cluster: nearly coincident points
            for p in w.points[..n].iter_mut() {
                *p = [
                    320.0 + rng.random_range(-1e-9..1e-9),
                    240.0 + rng.random_range(-1e-9..1e-9),
                ];
            }
        }
        14 => {
            // mirror image: no rigid motion explains it
            for p in w.points[..n].iter_mut() {
                p[0] = 640.0 - p[0];
            }
        }
        _ => {
            for p in w.points[..n].iter_mut() {
                p[0] += rng.random_range(-300.0..300.0);
                p[1] += rng.random_range(-300.0..300.0);
            }
        }
    }
}

#[test]
fn a_million_arbitrary_frames_never_panic_and_never_give_a_bad_command() {
    let s = random_scene(77, 8);
    let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, adaptive());
    file.law.visibility = Some(VisibilitySection {
        depth_bounds: Some((0.1, 3.0)),
        ..VisibilitySection::default()
    });
    (file.safety.max_linear, file.safety.max_angular) = (0.25, 0.8);
    file.safety.max_linear_accel = Some(5.0);
    let cfg = config(&file);
    let mut pipe = Pipeline::new(&cfg);
    let mut cam = Camera::new(
        s.intrinsics,
        SIZE,
        Imperfections {
            noise_px: 0.5,
            dropout: 0.02,
        },
        5,
    );
    let clean = cam.render(&s.current_pose, &s.world);
    let mut rng = StdRng::seed_from_u64(2026);
    let mut frame = Frame::default();
    let mut seq = 0u64;
    let mut by_status = [0u64; StatusCode::ALL.len()];
    for k in 0..FRAMES {
        let now = 1_000_000_000 + k * 1_000_000;
        seq += 1;
        let mut w = FeatureFrame {
            seq,
            capture_stamp_ns: now,
            publish_stamp_ns: now,
            point_count: 8,
            valid_mask: clean.valid,
            ..FeatureFrame::default()
        };
        for i in 0..8 {
            w.points[i] = [
                clean.xy[i].x + rng.random_range(-0.5..0.5),
                clean.xy[i].y + rng.random_range(-0.5..0.5),
            ];
        }
        let corrupted = rng.random_bool(0.5);
        if corrupted {
            corrupt(&mut rng, &mut w, &mut seq, now);
        }
        frame_from_wire(&w, &mut frame);
        let before = *pipe.counters();
        let cmd = pipe.tick(now, Some(&frame));
        assert!(cmd.screw.iter().all(|v| v.is_finite()), "frame {k}: {:?}", cmd.screw);
        assert!(
            cmd.screw.fixed_rows::<3>(0).amax() <= 0.25 + 1e-12 && cmd.screw.fixed_rows::<3>(3).amax() <= 0.8 + 1e-12
        );
        let rejected = pipe.counters().reasons.iter().sum::<u64>() > before.reasons.iter().sum::<u64>();
        if rejected {
            assert!(
                matches!(
                    cmd.status,
                    StatusCode::InvalidFrame
                        | StatusCode::Degenerate
                        | StatusCode::Stale
                        | StatusCode::Stalled
                        | StatusCode::Diverged
                ),
                "frame {k}: rejected but status {:?}",
                cmd.status
            );
        }
        by_status[cmd.status as usize] += 1;
    }
    let c = pipe.counters();
    eprintln!("{FRAMES} frames: statuses {by_status:?}; reasons {:?}", c.reasons);
    // Every corruption class was met and counted.
    assert!(c.frames_used > FRAMES / 4, "{c:?}");
    for (i, n) in c.reasons.iter().enumerate().take(8) {
        assert!(
            *n > 0,
            "reason {} never seen",
            servod::cycle::status::Reason::name_of(i)
        );
    }
}
