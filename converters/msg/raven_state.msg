# raven_2/raven_state: the Raven II control-loop state (1 kHz), as defined in the public Raven II
# sources (raven2 / raven2_sim msg/raven_state.msg). Shipped by ctxlog for bags that lack a
# message definition. Units: pos, pos_d micrometres; jpos, mpos degrees; grasp_d radians.
Header      hdr
int32       runlevel
int32       sublevel
int32       last_seq
int32[2]    type
int32[6]    pos
float32[18]   ori
float32[18]   ori_d
int32[6]    pos_d
duration    dt
int32[16]   encVals
int32[16]   dac_val
float32[16] tau
float32[16] mpos
float32[16] jpos
float32[16] mvel
float32[16] mvel_d
float32[16] jvel
float32[16] mpos_d
float32[16] jpos_d
float32[2]  grasp_d
float32[16] encoffsets
int32[16] current_cmd
char[1024] err_msg
float32[3] sim_mpos
float32[3] sim_mvel
float32[3] sim_jpos

int32 seg_label
