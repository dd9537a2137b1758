"""servod-vision: fiducial boards, their detection with OpenCV's ArUco module and edge
refinement, and a renderer that stands in for a camera on a simulated robot."""
