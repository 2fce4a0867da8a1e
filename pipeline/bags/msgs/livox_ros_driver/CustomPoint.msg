# One Livox return.
uint32 offset_time   # ns since CustomMsg.timebase
float32 x            # m
float32 y            # m
float32 z            # m
uint8 reflectivity   # 0..255
uint8 tag            # return / noise flags
uint8 line           # laser line, 0..5
