"""servod's Python side: the wire types and bus helpers every client shares (messages, bus),
a minimal tracker (tracker), the vision tracker (vision) and the Franka bridge (franka)."""
