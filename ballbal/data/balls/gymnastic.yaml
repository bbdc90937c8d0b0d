# Gymnastic ball of the thesis (5.1).
name: gymnastic
radius: 0.085     # m
mass: 0.417       # kg
inertia: 0.0012   # kg m^2, about any axis through the centre
