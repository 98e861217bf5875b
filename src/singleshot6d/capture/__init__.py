"""Your own object from photos of it on a printed ChArUco board: the board to print (board), the
rendered board capture with a known truth (render), and the labeller that turns photos into a
LINEMOD-layout dataset (label). docs/capture.md describes the workflow."""
