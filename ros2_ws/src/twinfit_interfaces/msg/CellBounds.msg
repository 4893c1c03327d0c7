# Robotic-cell bounds of the method for one assembly (metres).
float64 base_distance     # B: distance between the two arm bases
float64 parts_diameter    # D = d1 + d2: sum of the two parts' diameters
float64 cell_size         # C = B/2 + D/2 + arm_length
float64 cell_size_min     # C_min = D + arm_length (at B = D)
float64 single_side_deviation  # SSD = D/4 - B/4 + arm_length/2
