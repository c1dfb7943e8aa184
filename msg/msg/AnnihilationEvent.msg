# One antihydrogen annihilation detected on a surface of the GBAR free-fall chamber.
# Frame: origin at the source (the ion trap), z up; SI units.

uint8 SURFACE_WALL=0
uint8 SURFACE_FLOOR=1
uint8 SURFACE_CEILING=2
uint8 SURFACE_DISK_UPPER=3
uint8 SURFACE_DISK_LOWER=4

builtin_interfaces/Time stamp
uint32 run_id
uint64 event_id
float64 x_m
float64 y_m
float64 z_m
# Detected time since the photodetachment trigger, s.
float64 t_s
uint8 surface
