# MuJoCo-Warp settings: 200 Hz physics, 50 Hz control.
physics_dt: 0.005
decimation: 4
iterations: 10
ls_iterations: 20
sensors: false      # MJCF sensors off in MuJoCo-Warp (the env reads none; see SimConfig.sensors)
jacobian: auto      # auto | dense | sparse (SimConfig.jacobian)
