# A mark of one recorded expert demonstration (paper 002, Sec. III), as demonstration_recorder
# writes it into the demonstration's bag. SI units.
uint8 START = 0
uint8 GRASP = 1                   # the hand holds the box now: this hand pose is the demonstration
uint8 STOP = 2                    # the demonstration ended; success holds its outcome
uint8 ABORT = 3                   # discard the demonstration

builtin_interfaces/Time stamp
uint8 kind
uint64 demo_id
float64[3] box_dims_m             # edge lengths along the box frame's x, y, z (m)
string face                       # grasped face: +x -x +y -y +z -z (box axes)
string side                       # short or other (the thumb's side of that face)
uint32 repetition
bool success
string note
