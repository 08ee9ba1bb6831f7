"""SE(3) grasp densities (paper 001) and box-decomposition expert grasping (paper 002)."""
