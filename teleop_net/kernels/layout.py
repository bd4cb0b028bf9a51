"""Index constants of the flat arrays the side kernels share with their runtimes.

One module, so the simulator, the real-time node, the codec and the recorder agree on
what column ``k`` of an array means. Everything here is a plain integer, usable inside
jitted code as a compile-time constant.

Packet row (``PK_*``), one per sent sample, float64:
    seq, send time [s, sender's clock], wave value (3) [u_m forward or v_s backward,
    sqrt(W)], and, for the baselines and the metrics, the sender's q (3) [rad], qd (3)
    [rad/s] and measured external torque tau* (3) [N m].
"""

# ---- controllers -------------------------------------------------------------------------
CTRL_PROPOSED = 0   # seed: wave TDPA on master, channel, slave + PPC + fuzzy, laws (59)-(60)
CTRL_WAVE_TDPA = 1  # ref [20]: wave channel with channel observers/controllers only
CTRL_PD_D = 2       # ref [17] (Nuno et al. 2009): PD + damping, sqrt(1-mu) velocity scaling
CTRL_WAVE = 3       # Niemeyer-Slotine wave variables (textbook reference)

ROLE_MASTER = 0
ROLE_SLAVE = 1

OBS_EXACT = 0  # exact local channel observers (docs/model.md section 5): balance closes
OBS_PAPER = 1  # the paper's (41)-(42) with preset delay-rate bounds eps_1,2

# PPC laws (CP_PPC_ON; docs/model.md section 7): 0 off, otherwise which law
PPC_OFF = 0            # no PPC term
PPC_SAMPLED = 1        # sampled-data barrier on the predicted next error (the default)
PPC_SLOPE_LIMITED = 2  # d dR R with its slope clipped at g_max (the law before issue 15)
PPC_PRINTED = 3        # d dR R as printed (30), (55)-(56), no slope limit

# ---- packet row --------------------------------------------------------------------------
PK_SEQ = 0
PK_TSEND = 1
PK_WAVE = 2   # 3 entries
PK_Q = 5      # 3 entries
PK_QD = 8     # 3 entries
PK_TAU = 11   # 3 entries
PK_WIDTH = 14

# ---- controller parameters (float64 array) -----------------------------------------------
CP_CONTROLLER = 0   # CTRL_*
CP_ROLE = 1         # ROLE_*
CP_DT = 2           # control period [s]
CP_TORQUE_UNIT = 3  # N m per controller output unit (1e-3: printed gains read in mN m)
CP_B_WAVE = 4       # wave impedance b (33)-(34)
CP_B_IMP = 5        # impedance B (33)-(34)
CP_M_IMP = 6        # impedance M (37)
CP_DELTA = 7        # delta in r = qd + delta q - k tau* (6)-(7)
CP_K_SELF = 8       # k_m on the master, k_s on the slave
CP_K_OTHER = 9      # the other side's k (for the torque error)
CP_BETA = 10        # coupling gain beta (59)-(60)
CP_D_PPC = 11       # d_m, d_s (55)-(56)
CP_L_PPC = 12       # L: envelope convergence rate [1/s] (27)
CP_A0 = 13          # A(0) (27)
CP_AINF = 14        # A(inf) (27)
CP_H_PPC = 15       # H in (26), 0 < H < 1 (not printed: chosen)
CP_LAMBDA = 16      # fuzzy adaptation gain Lambda (61)-(62)
CP_OBSERVER = 17    # OBS_*
CP_EPS = 18         # eps_1/eps_2 of (41)-(42); < 0 means "estimate T' online, clip <= 1"
CP_GAIN_CAP = 19    # cap on passivity-controller gains (inf = uncapped); capped ticks counted
CP_NORM_FLOOR = 20  # floor on squared norms in the gain divisions
CP_X_CLIP = 21      # PPC: x = e/A is clipped to 1 - X_CLIP inside the envelope
CP_THETA_MAX = 22   # fuzzy weight projection bound |theta| <= THETA_MAX
CP_FUZZY_ON = 23    # 1: fuzzy approximator in the law, 0: off
CP_PPC_ON = 24      # PPC_*: which PPC law (0: none)
CP_SIDE_PC_ON = 25  # 1: master/slave observers + controllers (49)-(54)
CP_CHAN_PC_ON = 26  # 1: channel observers + controllers (45)-(48)
CP_KP = 27          # PD+d: proportional gain K [unit/rad]
CP_KD = 28          # PD+d: K_d [unit s/rad]
CP_DAMP = 29        # PD+d: damping B [unit s/rad]
CP_MU = 30          # PD+d: delay-rate bound mu (velocity scaling sqrt(1 - mu))
CP_GRAV_COMP = 31   # 1: model-based gravity compensation (PD+d, wave baselines)
CP_IDEAL_SENSOR = 32  # 1: tau* = true external torque (no force observer)
CP_FO_GAIN = 33     # momentum force-observer gain K_O [1/s]
CP_WAVE_RATE_GAIN = 34  # wave baseline: 1 multiplies received waves by sqrt(1 - T') (clip)
CP_Q_RANGE = 35     # fuzzy: membership centres span +- this [rad]
CP_QD_RANGE = 36    # fuzzy: membership centres span +- this [rad/s]
CP_N_SUB = 37       # plant integrator substeps per tick
CP_LEAK = 38        # fuzzy sigma-modification leakage (0 = none)
CP_EXT_KIND = 39    # operator.EXT_* model acting on this side's plant
CP_SAFE_DAMP = 40   # safe state: damping only, tau = -SAFE_DAMP qd [unit s/rad]
CP_PPC_GMAX = 41    # J_min/(h unit) [unit per unit e]: slope limit (slope_limited), 1/kappa (sampled)
N_CP = 42

# ---- controller state (float64 array) ----------------------------------------------------
CS_TICK = 0          # ticks run
CS_HAVE_RX = 1       # 1 once a packet has been accepted
CS_RX_SEQ = 2        # newest accepted sequence number
CS_RX_TSEND = 3      # its send time
CS_RX_WAVE = 4       # held received wave (3)
CS_RX_Q = 7          # held remote q (3)
CS_RX_QD = 10        # held remote qd (3)
CS_RX_TAU = 13       # held remote tau* (3)
CS_PPC_SIGN = 16     # per joint: +1 if e(0) >= 0 else -1 (3); 0 = not yet set
CS_E_CHAN = 19       # cumulative channel-observer energy after control [J-like]
CS_E_SIDE = 20       # cumulative side-observer energy after control
CS_TAU_PREV = 21     # last applied torque (3) [N m], for the chatter metric
CS_TAU_EXT = 24      # last true external torque (3) (ideal sensor)
CS_RATE_EST = 27     # smoothed (1 - T') estimate of the received stream
CS_SEQ_TX = 28       # next sequence number to send
CS_N_REJECT = 29     # packets rejected (stale, duplicate, non-finite)
CS_N_VIOL = 30       # PPC envelope violations (joint-ticks)
CS_N_SAT = 31        # torque-saturated joint-ticks
CS_N_CAP = 32        # ticks where a passivity gain hit the cap
CS_N_CHAN_ACT = 33   # ticks with the channel controller active
CS_N_SIDE_ACT = 34   # ticks with the side controller active
CS_SAFE = 35         # 1: safe state (no coupling, damping only) set by the runtime
CS_PPC_YLO = 36      # PPC slope-limit points (mirrored y = sign e/A), warm starts
CS_PPC_YHI = 37
CS_PPC_RPREV = 38    # sampled PPC: last tick's own r (3)
CS_PPC_CPREV = 41    # sampled PPC: last tick's applied controller torque (3) [unit]: motor
                     # torque after saturation, less gravity compensation
CS_PPC_Y = 44        # sampled PPC: last tick's predicted y = sign e^/A (3), warm start
CS_PPC_HIST = 47     # sampled PPC: 1 once RPREV/CPREV hold a tick of history (0 after safe state)
CS_PPC_Z = 48        # sampled PPC: last tick's z = sign e0/A (3), with DYDZ the warm start
CS_PPC_DYDZ = 51     # sampled PPC: last tick's dy/dz at the root (3)
N_CS = 54

# ---- per-tick recording row (float64) ----------------------------------------------------
REC_COLUMNS = (
    "t",
    "q0", "q1", "q2", "qd0", "qd1", "qd2",
    "tau0", "tau1", "tau2",                 # applied motor torque after saturation [N m]
    "text0", "text1", "text2",              # true tau_h (master) / tau_e (slave) [N m]
    "test0", "test1", "test2",              # measured tau_h* / tau_e* [N m]
    "r0", "r1", "r2",                       # own r (6)/(7)
    "rr0", "rr1", "rr2",                    # remote r as decoded: r_s(t-T2) / r_m(t-T1)
    "e0", "e1", "e2",                       # total error e_m (18) / e_s (19)
    "A",                                    # envelope A(t) (27)
    "qr0", "qr1", "qr2",                    # remote q as held (t-T)
    "tr0", "tr1", "tr2",                    # remote tau* as held (t-T)
    "P_chan", "P_chan_star", "G_chan",      # channel observer P_cm/P_cs before/after, gain
    "P_chan_exact", "P_chan_paper",         # both observers, whichever drives G_chan
    "P_side", "P_side_star", "G_side",      # master/slave observer (49)-(50), gain (53)-(54)
    "E_chan", "E_side",                     # cumulative energies after control
    "VI",                                   # V_m I_m (master) / V_s I_s (slave): port power
    "chan_in", "chan_out",                  # power into / out of the channel store
    "f0", "f1", "f2",                       # fuzzy outputs f^ (57) [controller units]
    "ppc0", "ppc1", "ppc2",                 # PPC outputs (55)-(56) [controller units]
    "n_rx", "rx_seq", "rx_age",             # accepted this tick, newest seq, t - t_send
    "n_sat", "n_viol", "safe",
)
REC_WIDTH = len(REC_COLUMNS)
REC = {name: i for i, name in enumerate(REC_COLUMNS)}
R_T = REC["t"]
R_Q = REC["q0"]
R_QD = REC["qd0"]
R_TAU = REC["tau0"]
R_TEXT = REC["text0"]
R_TEST = REC["test0"]
R_R = REC["r0"]
R_RR = REC["rr0"]
R_E = REC["e0"]
R_A = REC["A"]
R_QR = REC["qr0"]
R_TR = REC["tr0"]
R_P_CHAN = REC["P_chan"]
R_P_CHAN_STAR = REC["P_chan_star"]
R_G_CHAN = REC["G_chan"]
R_P_CHAN_EXACT = REC["P_chan_exact"]
R_P_CHAN_PAPER = REC["P_chan_paper"]
R_P_SIDE = REC["P_side"]
R_P_SIDE_STAR = REC["P_side_star"]
R_G_SIDE = REC["G_side"]
R_E_CHAN = REC["E_chan"]
R_E_SIDE = REC["E_side"]
R_VI = REC["VI"]
R_CIN = REC["chan_in"]
R_COUT = REC["chan_out"]
R_F = REC["f0"]
R_PPC = REC["ppc0"]
R_NRX = REC["n_rx"]
R_RXSEQ = REC["rx_seq"]
R_RXAGE = REC["rx_age"]
R_NSAT = REC["n_sat"]
R_NVIOL = REC["n_viol"]
R_SAFE = REC["safe"]

# fuzzy: per joint, inputs (qd_j, q_j), N_MF triangular memberships each
N_MF = 5
N_RULES = N_MF * N_MF
