std_msgs/Header header
int32[] wheels
int8[] from_branches
int8[] to_branches
geometry_msgs/Vector3 velocity
string cause
