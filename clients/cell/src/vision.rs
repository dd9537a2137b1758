//! The camera tracker of a simulated cell as a real vision pipeline: servod-vision
//! (clients/python) renders the printed board from the robot's camera pose and detects its
//! tags. This module reads the same board file, places the board in the simulated world and
//! describes the simulated camera for it.

use std::path::{Path, PathBuf};

use serde::Deserialize;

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

/// servod-vision's entry point in this checkout (it runs in the project's Python environment).
pub fn servod_vision() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../python/servod-vision")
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
/// lens, the board's pose, the image's blur and noise, and the scenario's capture →
/// publication latency.
pub fn sim_description(s: &Scenario, blur_px: f64, noise_grey: f64) -> String {
    let c = &s.camera;
    let rows: Vec<String> = BOARD_TO_WORLD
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
}
