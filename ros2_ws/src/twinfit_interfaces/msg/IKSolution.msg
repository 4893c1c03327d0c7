# One analytic IK solution of a UR5e.
# branch = 4*shoulder + 2*elbow + wrist, with shoulder 0 = left / 1 = right,
# elbow 0 = up / 1 = down, wrist 0 = not flipped / 1 = flipped.
uint8 branch
float64[6] positions      # rad, shoulder_pan ... wrist_3
