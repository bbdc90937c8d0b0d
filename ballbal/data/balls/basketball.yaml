# NBA-endorsed basketball of the thesis (5.1): a thin spherical shell, I close to 2/3 m r^2.
name: basketball
radius: 0.122     # m
mass: 0.94        # kg
inertia: 0.0093   # kg m^2, about any axis through the centre
