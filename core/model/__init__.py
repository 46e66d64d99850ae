"""The body model: skeleton and kinematics, the part SDF network and its priors, the posed
body's SDF and its mesh extraction, the shipped model bundle (paper sections 3-4)."""
