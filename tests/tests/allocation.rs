//! Zero heap allocations per steady-state cycle of the pipeline (validation, law, safety),
//! counted by a global allocator over 10 000 cycles with noisy frames, dropouts,
//! invalid frames and watchdog time-outs mixed in.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use servod::config::VisibilitySection;
use servod::cycle::frame::Frame;
use servod::cycle::motion::RobotSample;
use servod::cycle::pipeline::Pipeline;
use servod_sim::world::{Camera, Imperfections};
use servod_truth::{adaptive, config, config_file, constant, random_scene, SIZE};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn ten_thousand_cycles_allocate_nothing() {
    let s = random_scene(3, 12);
    let mut file = config_file(&s.desired_px, &s.intrinsics, s.d_star, adaptive());
    file.law.visibility = Some(VisibilitySection {
        depth_bounds: Some((0.1, 3.0)),
        ..VisibilitySection::default()
    });
    (file.safety.max_linear, file.safety.max_angular) = (0.25, 0.8);
    (file.safety.max_linear_accel, file.safety.max_angular_accel) = (Some(2.0), Some(4.0));
    // n* given: every frame also takes the fit with n* held fixed.
    file.target.normal_star = Some((s.n_star.x, s.n_star.y, s.n_star.z));
    // Frames fused through the robot's measured motion as well (core/fusion.rs).
    file.robot.frame_weight = 0.2;
    let cfg = config(&file);
    let mut pipe = Pipeline::new(&cfg);
    let mut cam = Camera::new(
        s.intrinsics,
        SIZE,
        Imperfections {
            noise_px: 0.7,
            dropout: 0.05,
        },
        9,
    );
    // Frames prepared before counting; a few are corrupted on purpose.
    let mut frames = Vec::with_capacity(10_000);
    for k in 0..10_000u64 {
        let mut points = cam.render(&s.current_pose, &s.world);
        if k % 97 == 0 {
            points.xy[3].x = f64::NAN;
        }
        if k % 89 == 0 {
            points.valid &= 0b111;
        }
        if k % 83 == 0 {
            // collinear
            for i in 0..points.len {
                points.xy[i] = nalgebra::Vector2::new(i as f64, 2.0 * i as f64);
            }
        }
        frames.push(Frame {
            seq: k + 1,
            stamp_ns: 1_000_000 * (k + 1),
            count: 12,
            points,
        });
    }
    // Robot states for the frame-age compensation: the camera's pose each cycle, a few of
    // them non-finite, jumping, or gone for a while (the commands then stand in).
    let states: Vec<_> = frames
        .iter()
        .map(|f| {
            let mut r = RobotSample::camera(3, f.seq, f.stamp_ns, &s.current_pose, [0.0; 6]);
            match f.seq % 500 {
                7 => r.position[0] = f64::NAN,
                11 => r.position[2] += 0.3,
                _ => {}
            }
            r
        })
        .collect();
    let mut checksum = 0.0;
    let mut sources = [0u32; 4];
    COUNTING.store(true, Ordering::SeqCst);
    for (k, f) in frames.iter().enumerate() {
        // every 1000 cycles, a 300 ms gap in the frames exercises the watchdog ramp.
        let frame = if k % 1000 > 700 { None } else { Some(f) };
        if k % 1000 < 400 || k % 1000 > 450 {
            let _ = pipe.observe_robot(f.stamp_ns, &states[k]);
        }
        let cmd = pipe.tick(f.stamp_ns, frame);
        sources[cmd.compensation.0 as usize] += 1;
        checksum += cmd.screw.sum();
    }
    COUNTING.store(false, Ordering::SeqCst);
    let n = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(checksum.is_finite());
    let c = pipe.counters();
    assert!(
        c.frames_used > 5000 && c.status[servod::cycle::status::StatusCode::Stale as usize] > 0,
        "{c:?}"
    );
    assert_eq!(n, 0, "{n} allocations in 10 000 cycles");
    // The fusion ran on most frames (it restarts after each gap and each refused state).
    assert!(c.frames_fused > 3000, "{c:?}");
    // Both sources of the compensation ran (1: robot state, 2: commands).
    assert!(sources[1] > 1000 && sources[2] > 10, "{sources:?}");

    // The non-planar path (virtual plane, fundamental matrix) as well.
    let s2 = servod_truth::random_scene_with_relief(5, 12, 0.08);
    let mut file2 = config_file(&s2.desired_px, &s2.intrinsics, s2.d_star, constant(0.5));
    file2.target.plane_points = Some(vec![0, 1, 2]);
    let mut ctl = servod::core::Controller::new(config(&file2).controller);
    let mut cam2 = Camera::new(
        s2.intrinsics,
        SIZE,
        Imperfections {
            noise_px: 0.3,
            dropout: 0.0,
        },
        3,
    );
    let frames2: Vec<_> = (0..2000).map(|_| cam2.render(&s2.current_pose, &s2.world)).collect();
    let mut used = 0;
    COUNTING.store(true, Ordering::SeqCst);
    for f in &frames2 {
        if let Ok(out) = ctl.step(f) {
            used += out.plane.is_some_and(|p| !p.low_parallax) as u32;
        }
    }
    COUNTING.store(false, Ordering::SeqCst);
    let n = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(used > 1000, "the epipolar path ran {used} times");
    assert_eq!(n, 0, "{n} allocations in 2 000 non-planar steps");
    // The counter does see allocations (so the zero above means something).
    COUNTING.store(true, Ordering::SeqCst);
    let b = std::hint::black_box(Box::new(1u64));
    COUNTING.store(false, Ordering::SeqCst);
    drop(b);
    assert!(ALLOCATIONS.load(Ordering::SeqCst) >= 1);
}
