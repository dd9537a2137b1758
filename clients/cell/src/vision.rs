//! The camera tracker of a simulated cell as a real vision pipeline: servod-vision
//! (clients/python) renders the printed board (or the white marks) from the robot's camera
//! pose and detects its tags (or tracks its marks). This module reads the same target file,
//! places the target in the simulated world and describes the simulated camera for it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use servod_sim::scenario::Scenario;

/// One tag of a board file: id, centre (board frame: x right, y down, metres) and side.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tag {
    /// Tag id in its family.
    pub id: u32,
    /// Centre, metres.
    pub center: (f64, f64),
    /// Side of the outer black square, metres.
    pub side: f64,
}

/// A board file (DESIGN.md, "Fiducial targets").
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Board {
    /// Tag family, e.g. "tag36h11".
    pub family: String,
    /// The tags; tag k gives points 4k … 4k+3.
    pub tags: Vec<Tag>,
}

impl Board {
    /// Reads a board file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        ron::from_str(&text).map_err(|e| anyhow::anyhow!("{}:{}: {}", path.display(), e.span.start, e.code))
    }

    /// Outer corners in point order (top-left, top-right, bottom-right, bottom-left per tag),
    /// board frame, metres.
    pub fn corners(&self) -> Vec<(f64, f64)> {
        self.tags
            .iter()
            .flat_map(|t| {
                let (x, y, h) = (t.center.0, t.center.1, t.side / 2.0);
                [(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)]
            })
            .collect()
    }
}

/// A mark's centre on its plane: (x, y), or (x, y, z) for marks on several planes, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Centre {
    /// On the plane z = 0.
    Plane((f64, f64)),
    /// On the plane z.
    Space((f64, f64, f64)),
}

/// One mark of a mark target file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mark {
    /// Centre, metres.
    pub center: Centre,
    /// Radius, metres.
    pub radius: f64,
}

/// A mark target file (servod-vision's marks.py: white marks whose centres of gravity are
/// the points; point i is mark i).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Marks {
    /// The marks.
    pub marks: Vec<Mark>,
    /// Where the marks are in the first image, pixels (what a user clicks on).
    #[serde(default)]
    pub seeds: Option<Vec<(f64, f64)>>,
}

impl Marks {
    /// Reads a mark target file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        ron::from_str(&text).map_err(|e| anyhow::anyhow!("{}:{}: {}", path.display(), e.span.start, e.code))
    }

    /// Mark centres, metres (z = 0 for a planar file).
    pub fn centres(&self) -> Vec<(f64, f64, f64)> {
        self.marks
            .iter()
            .map(|m| match m.center {
                Centre::Plane((x, y)) => (x, y, 0.0),
                Centre::Space(c) => c,
            })
            .collect()
    }

    /// The same marks seeded with where the scenario's true camera sees their centres from
    /// the initial pose (what a user would click on in the first image).
    pub fn seeded_for(&self, s: &Scenario) -> anyhow::Result<Self> {
        let mut camera = s.true_camera(0);
        camera.imperfections = servod_sim::world::Imperfections::NONE;
        let seen = camera.render(&s.initial.pose(), &s.world());
        anyhow::ensure!(
            seen.count_valid() == self.marks.len(),
            "a mark is not in view at the initial pose"
        );
        Ok(Self {
            seeds: Some((0..seen.len).map(|i| (seen.xy[i].x, seen.xy[i].y)).collect()),
            ..self.clone()
        })
    }
}

/// The demo's scenario with the marks' centres as the target (the marks file's frame is the
/// world's): the Table I displacement for marks on several planes (the virtual plane
/// through marks 0, 1, 2), the default demo's for a planar file.
pub fn marks_scenario(m: &Marks) -> Scenario {
    let centres = m.centres();
    let planar = centres.iter().all(|c| c.2 == 0.0);
    let mut s = if planar {
        Scenario::default_demo()
    } else {
        Scenario::twelve_marks_table_i()
    };
    s.target = centres;
    s.plane_points = (!planar).then(|| vec![0, 1, 2]);
    s.noise_px = 0.0; // the noise is in the image now
    s.description = format!(
        "{} tracked through images: servod-vision renders {} white marks{} from the robot's camera pose \
         (blur, noise) and tracks their centres of gravity.",
        if planar {
            "The demo's displacement and coarse calibration"
        } else {
            "The paper's Table I displacement, coarse calibration"
        },
        m.marks.len(),
        if planar { "" } else { " on their planes" }
    );
    s
}

/// A target file as servod-vision reads it: a tag board or marks.
pub enum Target {
    /// A board of tags.
    Tags(Board),
    /// White marks.
    Marks(Marks),
}

impl Target {
    /// Reads a board or a mark target file (marks files have `marks:`).
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        match Marks::load(path) {
            Ok(m) => Ok(Self::Marks(m)),
            Err(_) => Ok(Self::Tags(Board::load(path)?)),
        }
    }

    /// The demo's scenario for this target.
    pub fn scenario(&self) -> Scenario {
        match self {
            Self::Tags(b) => scenario(b),
            Self::Marks(m) => marks_scenario(m),
        }
    }

    /// The target's pose in the simulated world (target → world).
    pub fn to_world(&self) -> [[f64; 4]; 4] {
        match self {
            Self::Tags(_) => BOARD_TO_WORLD,
            Self::Marks(_) => IDENTITY,
        }
    }
}

const IDENTITY: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// The board's pose in the simulated world (board → world, row-major 4×4): the board lies in
/// the plane z = 0 facing the demo's cameras, which look along +z with image x along world
/// −x and image y along world −y, so the board appears upright from the desired pose.
pub const BOARD_TO_WORLD: [[f64; 4]; 4] = [
    [-1.0, 0.0, 0.0, 0.0],
    [0.0, -1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// The shipped board (deploy/board.ron).
pub fn shipped_board_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/board.ron")
}

/// The shipped twelve marks on three planes (deploy/marks-table-i.ron).
pub fn shipped_marks_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/marks-table-i.ron")
}

/// servod-vision's niceness, as deploy/servod-vision.service gives it (the units test holds
/// the two together): the camera before the host's ordinary load. At 10, two busy processes
/// on this 2-core VM left the tracker 3 fps and servod stale between its frames. Set by root
/// only; elsewhere `nice` says so and runs it at the caller's.
pub const TRACKER_NICE: i32 = -5;

/// servod-vision's entry point in this checkout (it runs in the project's Python environment).
pub fn servod_vision() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../python/servod-vision")
}

/// The JSON line servod-vision's `run` closes with: per frame, ms (p50 and p99).
#[derive(Debug, Clone, Copy, Deserialize)]
#[allow(missing_docs)] // the p99 beside each documented p50
pub struct TrackerSummary {
    /// Frames published.
    pub frames: u64,
    /// The camera latency modelled (each frame held until this long after its capture).
    pub latency_ms: f64,
    /// The tracker's own call (tracking, or detection).
    pub detection_ms_p50: f64,
    pub detection_ms_p99: f64,
    /// Capture -> image in hand: the sim source's rendering.
    pub source_ms_p50: f64,
    pub source_ms_p99: f64,
    /// Image in hand -> handed to the bus: what servod-vision adds to a camera's latency.
    pub processing_ms_p50: f64,
    pub processing_ms_p99: f64,
    /// Capture -> publication, as the frames' stamps say (the source and the latency in).
    pub capture_to_publish_ms_p50: f64,
    pub capture_to_publish_ms_p99: f64,
}

impl TrackerSummary {
    /// The last summary in a tracker's log, if it wrote one.
    pub fn from_log(log: &str) -> Option<Self> {
        log.lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .and_then(|l| serde_json::from_str(l).ok())
    }
}

/// The demo's scenario with the board's corners as the target: servod sees what
/// servod-vision detects in rendered images, not exact points.
pub fn scenario(board: &Board) -> Scenario {
    let mut s = Scenario::default_demo();
    let m = BOARD_TO_WORLD;
    s.target = board
        .corners()
        .iter()
        .map(|&(x, y)| (m[0][0] * x + m[0][3], m[1][1] * y + m[1][3], m[2][3]))
        .collect();
    s.noise_px = 0.0; // the noise is in the image now
    s.description = format!(
        "The demo's displacement and coarse calibration, tracked through images: servod-vision renders the \
         {}-tag {} board from the robot's camera pose (blur, noise) and detects its corners.",
        board.tags.len(),
        board.family
    );
    s
}

/// The sim description servod-vision's `sim` source reads (JSON): the true camera and its
/// lens, the target's pose `to_world`, the image's blur and noise, and the scenario's
/// capture → publication latency.
pub fn sim_description(s: &Scenario, to_world: &[[f64; 4]; 4], blur_px: f64, noise_grey: f64) -> String {
    let c = &s.camera;
    let rows: Vec<String> = to_world
        .iter()
        .map(|r| format!("[{:?}, {:?}, {:?}, {:?}]", r[0], r[1], r[2], r[3]))
        .collect();
    let d = s.lens.coefficients();
    format!(
        "{{\"camera\": {{\"fx\": {:?}, \"fy\": {:?}, \"skew\": {:?}, \"cx\": {:?}, \"cy\": {:?}, \"width\": {}, \"height\": {}}}, \
         \"distortion\": [{:?}, {:?}, {:?}, {:?}, {:?}], \
         \"board_to_world\": [{}], \"blur_px\": {blur_px:?}, \"noise_grey\": {noise_grey:?}, \"latency_ms\": {:?}}}\n",
        c.fx,
        c.fy,
        c.skew,
        c.cx,
        c.cy,
        c.width,
        c.height,
        d[0],
        d[1],
        d[2],
        d[3],
        d[4],
        rows.join(", "),
        s.latency_ms
    )
}

/// A camera file (servod-vision's `--camera`) of the scenario's true camera and lens: what
/// `servod-vision calibrate` writes after a perfect calibration.
pub fn camera_file(s: &Scenario) -> String {
    let (c, l) = (&s.camera, &s.lens);
    format!(
        "// The simulated cell's true camera and lens.\n\
         (width: {}, height: {}, fx: {:?}, fy: {:?}, skew: {:?}, cx: {:?}, cy: {:?},\n \
         distortion: (k1: {:?}, k2: {:?}, p1: {:?}, p2: {:?}, k3: {:?}))\n",
        c.width, c.height, c.fx, c.fy, c.skew, c.cx, c.cy, l.k1, l.k2, l.p1, l.p2, l.k3
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_board_has_sixteen_points_seen_from_both_poses() {
        let b = Board::load(&shipped_board_file()).unwrap();
        assert_eq!((b.family.as_str(), b.tags.len()), ("tag36h11", 4));
        let s = scenario(&b);
        assert_eq!(s.target.len(), 16);
        let d = s.desired_pixels();
        assert_eq!(d.count_valid(), 16);
        // Upright from the desired pose: tag 0's top-left is left of its top-right and above
        // its bottom-left in the image.
        assert!(d.xy[0].x < d.xy[1].x && d.xy[0].y < d.xy[3].y, "{:?}", &d.xy[..4]);
    }

    #[test]
    fn the_shipped_mark_targets_are_the_twelve_mark_scenarios_and_seeded_in_view() {
        let m = Marks::load(&shipped_marks_file()).unwrap();
        let s = marks_scenario(&m);
        // The same marks as the mock cell's twelve-mark scenario (which sums its offsets).
        let mock = Scenario::twelve_marks_table_i().target;
        assert_eq!(s.target.len(), mock.len());
        for (a, b) in s.target.iter().zip(&mock) {
            assert!(
                (a.0 - b.0).abs() + (a.1 - b.1).abs() + (a.2 - b.2).abs() < 1e-12,
                "{a:?} {b:?}"
            );
        }
        assert_eq!(s.plane_points, Some(vec![0, 1, 2]));
        let seeded = m.seeded_for(&s).unwrap();
        let text = ron::ser::to_string_pretty(&seeded, Default::default()).unwrap();
        let back: Marks = ron::from_str(&text).unwrap();
        assert_eq!(back.seeds.as_ref().map(Vec::len), Some(12));
        assert_eq!(back.marks, m.marks);
        let four = Marks::load(&shipped_board_file().with_file_name("marks-four.ron")).unwrap();
        assert_eq!(marks_scenario(&four).plane_points, None);
        assert!(matches!(Target::load(&shipped_board_file()).unwrap(), Target::Tags(_)));
    }
}
