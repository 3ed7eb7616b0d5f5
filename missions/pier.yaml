# yaml-language-server: $schema=../covplan/mission/mission.schema.json
# A bridge pier from a survey: the LAZ scan in ETRS89 / UTM 32N (EPSG:25832), building class
# only, the pier's foot as the local origin, the world frame anchored on Earth by the scan's
# CRS. Three drones, a 3 m stand-off; the hammerhead's underside (8 m up) is inspected, the
# ground face is not.
name: pier
structure:
  path: ../examples/pier_scan.laz
  voxel: 0.4
  k: 10
  classes: [6]
  offset: [500300.0, 5400200.0, 0.0]
geo: from-structure
footprint: {D: 3.0, alpha: 0.515, beta: 0.485, gamma: 1.0}
collision: {rho: 1.0, structure: true}
agents:
  - {name: p1, position: [-5.0, -8.0, 3.0], direction: [1, 0, 0]}
  - {name: p2, position: [5.0, 0.0, 5.0], direction: [-1, 0, 0]}
  - {name: p3, position: [-5.0, 8.0, 7.0], direction: [1, 0, 0]}
planner:
  duration: 120.0
  dt: 0.02
  max_speed: 1.0
  max_turn_rate: 1.0
  bounds: {min: [-15, -15, 1.0], max: [15, 15, 15]}
smooth: {speed: 1.0, accel: 1.0, yaw_rate: 0.5, rate: 200}
