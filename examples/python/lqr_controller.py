#!/usr/bin/env python3
"""An external controller for twip-rig in Python (docs/external-controller.md, ABI version 1).

The same law as examples/external_lqr.rs: a discrete-time LQR on the linear model of eq. (4)
(the paper's Table 1), u = -K (X - X̄), the position and velocity errors clamped to ±1 m and
±1 m/s, for Q = diag(10000, 0, 5, 0), R = 1, on the zero-order-hold discretization with the
rig's control period. Pure Python (no numpy): the matrix exponential by scaling and squaring
and a Taylor series, the discrete Riccati equation by the structure-preserving doubling
algorithm (a Riccati iteration that squares its horizon each step, so 4x4 arithmetic in pure
Python converges in a few dozen steps where the Rust example's plain iteration takes thousands).

The rig starts it (controller.law = "external"):

    twip-rig sim --set controller.law=\\"external\\" \\
        --set 'controller.external.command=["python3","examples/python/lqr_controller.py"]'

`--print-gain` prints the gain for a 1 ms period and the Riccati residual, then exits.
Needs the iceoryx2 package of the rig's iceoryx2 version: pip install iceoryx2==0.10.0.
"""

import ctypes
import math
import os
import sys
import time

# ---------------------------------------------------------------------------------------------
# The ABI (shared-types/src/external.rs). Both structs are #[repr(C)], native byte order
# (little-endian on every platform the rig runs on), no padding, alignment 8. The field order
# below is the Rust order; the asserts after the classes hold the sizes and offsets to the
# documented ones.
# ---------------------------------------------------------------------------------------------

EXTERNAL_ABI_VERSION = 1
"""ExternalState.abi_version carries it; ExternalCommand.abi_version must echo it."""

EXTERNAL_LAST = 1
"""ExternalState.flags bit: the last state of the run; no command is expected, exit 0."""


class ExternalState(ctypes.Structure):
    """The rig -> the controller, once per control period (160 bytes). Times are ns on the
    rig's clock (CLOCK_MONOTONIC in real time, the simulated clock in lockstep)."""

    _fields_ = [
        ("abi_version", ctypes.c_uint32),  # 0: EXTERNAL_ABI_VERSION
        ("flags", ctypes.c_uint32),  # 4: EXTERNAL_* bits
        ("seq", ctypes.c_uint64),  # 8: request number; the command echoes it
        ("sampled_ns", ctypes.c_uint64),  # 16: when the state was sampled
        ("issued_ns", ctypes.c_uint64),  # 24: the command's stamp; the command echoes it
        ("deadline_ns", ctypes.c_uint64),  # 32: the command must arrive before this
        ("motion_start_ns", ctypes.c_uint64),  # 40: the target's t = 0
        ("state", ctypes.c_double * 4),  # 48: X = [phi rad, phi' rad/s, x m, x' m/s]
        ("target", ctypes.c_double * 4),  # 80: the target X̄ at sampled_ns
        ("applied_torque_nm", ctypes.c_double),  # 112: torque acting at sampled_ns
        ("acting_issued_ns", ctypes.c_uint64),  # 120: stamp of the newest acting command
        ("acting_since_ns", ctypes.c_uint64),  # 128: when it started acting
        ("torque_limit_nm", ctypes.c_double),  # 136: |torque| beyond this is rejected
        ("period_ns", ctypes.c_uint64),  # 144: the control period
        ("design_delay_ns", ctypes.c_uint64),  # 152: the input delay the rig assumes
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name: iceoryx2 opens a service only when the payload's name, size
        and alignment equal the ones it was created with (the Rust type's
        `type_name("twip::ExternalState")`). iceoryx2.get_type_name() calls this."""
        return "twip::ExternalState"


class ExternalCommand(ctypes.Structure):
    """The controller -> the rig: the answer to one ExternalState (48 bytes)."""

    _fields_ = [
        ("abi_version", ctypes.c_uint32),  # 0: EXTERNAL_ABI_VERSION, echoed
        ("reserved", ctypes.c_uint32),  # 4: zero
        ("state_seq", ctypes.c_uint64),  # 8: the state's seq
        ("issued_ns", ctypes.c_uint64),  # 16: the state's issued_ns
        ("token", ctypes.c_uint64),  # 24: TWIP_EXTERNAL_TOKEN
        ("torque_nm", ctypes.c_double),  # 32: finite, within ±torque_limit_nm
        ("client_value", ctypes.c_uint64),  # 40: free (here: compute time, ns); recorded only
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name of the Rust type (`twip::ExternalCommand`)."""
        return "twip::ExternalCommand"


assert ctypes.sizeof(ExternalState) == 160 and ctypes.alignment(ExternalState) == 8
assert ctypes.sizeof(ExternalCommand) == 48 and ctypes.alignment(ExternalCommand) == 8
assert [getattr(ExternalState, f[0]).offset for f in ExternalState._fields_] == [
    0, 4, 8, 16, 24, 32, 40, 48, 80, 112, 120, 128, 136, 144, 152
]
assert [getattr(ExternalCommand, f[0]).offset for f in ExternalCommand._fields_] == [
    0, 4, 8, 16, 24, 32, 40
]

ENV_ICEORYX2_CONFIG = "TWIP_ICEORYX2_CONFIG"  # path of the rig's iceoryx2 config (TOML)
ENV_RIG_NAME = "TWIP_RIG_NAME"  # services are under twip/<rig>/external/
ENV_TOKEN = "TWIP_EXTERNAL_TOKEN"  # decimal u64, in every command

# ---------------------------------------------------------------------------------------------
# The law: small dense-matrix helpers (lists of rows), the ZOH discretization, the DARE.
# ---------------------------------------------------------------------------------------------


def mat_mul(a, b):
    """a @ b."""
    bt = list(zip(*b))
    return [[sum(x * y for x, y in zip(row, col)) for col in bt] for row in a]


def mat_add(a, b, sb=1.0):
    """a + sb * b."""
    return [[x + sb * y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]


def mat_scale(a, s):
    return [[s * x for x in row] for row in a]


def transpose(a):
    return [list(col) for col in zip(*a)]


def identity(n):
    return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]


def inverse(a):
    """a⁻¹ by Gauss-Jordan elimination with partial pivoting."""
    n = len(a)
    m = [list(row) + e for row, e in zip(a, identity(n))]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        if m[p][c] == 0.0:
            raise ZeroDivisionError("singular matrix")
        m[c], m[p] = m[p], m[c]
        pivot = m[c][c]
        m[c] = [x / pivot for x in m[c]]
        for r in range(n):
            if r != c and m[r][c] != 0.0:
                f = m[r][c]
                m[r] = [x - f * y for x, y in zip(m[r], m[c])]
    return [row[n:] for row in m]


def norm_inf(a):
    return max(sum(abs(x) for x in row) for row in a)


def expm(a):
    """e^a: scaled until ‖a / 2^s‖ ≤ 1/2, a Taylor series to 20 terms, squared s times."""
    s = max(0, math.ceil(math.log2(norm_inf(a) / 0.5))) if norm_inf(a) > 0.5 else 0
    x = mat_scale(a, 1.0 / 2**s)
    n = len(a)
    result, term = identity(n), identity(n)
    for k in range(1, 21):
        term = mat_scale(mat_mul(term, x), 1.0 / k)
        result = mat_add(result, term)
    for _ in range(s):
        result = mat_mul(result, result)
    return result


def model():
    """A and B of eq. (4) for Table 1 (M = 8, M_w = 4, l = 1, r = 0.25, g = 10, I_B = 12,
    I_w = 0.125): the same numbers as examples/external_lqr.rs."""
    a = [
        [0.0, 1.0, 0.0, 0.0],
        [140.0 / 27.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [-80.0 / 27.0, 0.0, 0.0, 0.0],
    ]
    b = [[0.0], [-23.0 / 108.0], [0.0], [11.0 / 27.0]]
    return a, b


def discretize(a, b, h):
    """Ad, Bd of the zero-order hold: exp([A B; 0 0] h) = [Ad Bd; 0 1]."""
    n = len(a)
    m = [[a[i][j] * h for j in range(n)] + [b[i][0] * h] for i in range(n)]
    m.append([0.0] * (n + 1))
    e = expm(m)
    return [row[:n] for row in e[:n]], [[row[n]] for row in e[:n]]


def dare(ad, bd, q, r):
    """P of the discrete algebraic Riccati equation
    P = Ad' P Ad - Ad' P Bd (r + Bd' P Bd)⁻¹ Bd' P Ad + Q, by the structure-preserving doubling
    algorithm (Chu, Fan, Lin 2005): A ← A (I + G H)⁻¹ A, G ← G + A (I + G H)⁻¹ G A',
    H ← H + A' H (I + G H)⁻¹ A, from A = Ad, G = Bd r⁻¹ Bd', H = Q; H converges to P."""
    n = len(ad)
    ak, gk, hk = ad, mat_scale(mat_mul(bd, transpose(bd)), 1.0 / r), q
    for _ in range(100):
        w = inverse(mat_add(identity(n), mat_mul(gk, hk)))
        aw = mat_mul(ak, w)
        a_next = mat_mul(aw, ak)
        g_next = mat_add(gk, mat_mul(mat_mul(aw, gk), transpose(ak)))
        h_next = mat_add(hk, mat_mul(mat_mul(transpose(ak), hk), mat_mul(w, ak)))
        change = norm_inf(mat_add(h_next, hk, -1.0)) / norm_inf(h_next)
        ak, gk, hk = a_next, g_next, h_next
        if change < 1e-14:
            break
    return hk


def lqr_gain(h, q_diag=(10_000.0, 0.0, 5.0, 0.0), r=1.0):
    """K = (r + Bd' P Bd)⁻¹ Bd' P Ad for the period h, s; and the DARE's relative residual."""
    a, b = model()
    ad, bd = discretize(a, b, h)
    q = [[q_diag[i] if i == j else 0.0 for j in range(4)] for i in range(4)]
    p = dare(ad, bd, q, r)
    bt_p = mat_mul(transpose(bd), p)
    s = r + mat_mul(bt_p, bd)[0][0]
    k = [x / s for x in mat_mul(bt_p, ad)[0]]
    # The residual of the Riccati equation with this P and K: a check of the whole chain.
    closed = mat_add(ad, mat_mul(bd, [k]), -1.0)
    rhs = mat_add(q, mat_mul(mat_mul(transpose(ad), p), closed))
    residual = norm_inf(mat_add(rhs, p, -1.0)) / norm_inf(p)
    return k, residual


POSITION_ERROR_M = 1.0
"""The largest position error the law acts on, m (as examples/external_lqr.rs)."""
VELOCITY_ERROR_M_S = 1.0
"""The largest velocity error the law acts on, m/s."""


def torque(k, s):
    """u = -K (X - X̄) with the position and velocity errors clamped (the target runs off faster
    than the pendulum can follow; the clamp keeps the linear law from saturating), then
    clamped to the rig's torque limit (a command beyond it is rejected, not clamped)."""
    x, t = s.state, s.target
    e2 = min(max(x[2] - t[2], -POSITION_ERROR_M), POSITION_ERROR_M)
    e3 = min(max(x[3] - t[3], -VELOCITY_ERROR_M_S), VELOCITY_ERROR_M_S)
    u = -(k[0] * (x[0] - t[0]) + k[1] * (x[1] - t[1]) + k[2] * e2 + k[3] * e3)
    limit = s.torque_limit_nm
    return min(max(u, -limit), limit)


# ---------------------------------------------------------------------------------------------
# The exchange with the rig.
# ---------------------------------------------------------------------------------------------

RIG_SILENCE_S = 10.0
"""No state for this long: the rig is gone, exit 1."""


def fail(message, code=2):
    print(f"lqr_controller.py: {message}", file=sys.stderr)
    sys.exit(code)


def environment():
    """The config path, the rig's name and the token, or exit 2 naming what is missing."""
    values = {}
    for name in (ENV_ICEORYX2_CONFIG, ENV_RIG_NAME, ENV_TOKEN):
        value = os.environ.get(name)
        if not value:
            fail(
                f"environment variable {name} is not set: the rig sets it when it starts the "
                "controller (controller.external.command), or see <rig.out_dir>/external.env "
                "for a controller started by hand"
            )
        values[name] = value
    try:
        token = int(values[ENV_TOKEN], 10)
        if not 0 <= token < 2**64:
            raise ValueError("out of range")
    except ValueError as e:
        fail(f"{ENV_TOKEN}={values[ENV_TOKEN]!r} is not a decimal u64 ({e})")
    return values[ENV_ICEORYX2_CONFIG], values[ENV_RIG_NAME], token


def main():
    if "--print-gain" in sys.argv:
        k, residual = lqr_gain(0.001)
        print(f"K = {k}\nDARE relative residual = {residual:.2e}")
        return 0

    config_path, rig_name, token = environment()
    try:
        import iceoryx2 as iox2
    except ImportError:
        fail("the iceoryx2 package is missing: pip install iceoryx2==0.10.0")

    # The gain for the usual 1 ms period, before connecting: the first state must not wait for
    # it. Another period (state.period_ns) gets its own gain on its first state.
    gains = {1_000_000: lqr_gain(1e-3)[0]}

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    # The rig's config file holds its private root path and file prefix: without it this
    # process would look for the services in iceoryx2's default place and never find them.
    config = iox2.config.from_file(iox2.FilePath.new(config_path))
    # Signals stay Python's (and the rig's: it ends the client with SIGTERM after the last
    # state's grace second).
    node = (
        iox2.NodeBuilder.new()
        .config(config)
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )

    def service(suffix):
        return iox2.ServiceName.new(f"twip/{rig_name}/external/{suffix}")

    # The rig created the services with its QoS; the config file's defaults are that QoS, so
    # open_or_create opens them as they are. The payload types must match by name, size and
    # alignment (ExternalState.type_name() etc.).
    state_sub = (
        node.service_builder(service("state"))
        .publish_subscribe(ExternalState)
        .open_or_create()
        .subscriber_builder()
        .create()
    )
    command_pub = (
        node.service_builder(service("command"))
        .publish_subscribe(ExternalCommand)
        .open_or_create()
        .publisher_builder()
        .create()
    )
    state_ready = node.service_builder(service("state-ready")).event().open_or_create()
    state_ready = state_ready.listener_builder().create()
    command_ready = node.service_builder(service("command-ready")).event().open_or_create()
    command_ready = command_ready.notifier_builder().create()
    # The rig counts the client as connected once the state has a subscriber and the command
    # service a publisher of this process: from here on states come.

    state = ExternalState()  # the newest state, copied out of shared memory
    state_addr = ctypes.addressof(state)
    command = ExternalCommand(abi_version=EXTERNAL_ABI_VERSION, reserved=0, token=token)
    wait = iox2.Duration.from_millis(100)
    answered = 0
    last_state_at = time.monotonic()

    while True:
        # Only the newest state may be answered (the rig rejects an answer to an older one as
        # stale): take every sample there is and keep the last.
        got = False
        while True:
            sample = state_sub.receive()
            if sample is None:
                break
            ctypes.memmove(state_addr, sample.payload_ptr, 160)
            sample.delete()  # hand the sample back to the rig's publisher now
            got = True
        if not got:
            if time.monotonic() - last_state_at > RIG_SILENCE_S:
                fail(f"no state from the rig for {RIG_SILENCE_S:.0f} s: the rig is gone", 1)
            # Sleep until the rig's state-ready event (it follows every state), at most 100 ms.
            state_ready.timed_wait(wait)
            continue
        started = time.perf_counter_ns()
        last_state_at = time.monotonic()

        if state.abi_version != EXTERNAL_ABI_VERSION:
            fail(f"the rig speaks ABI version {state.abi_version}, this client {EXTERNAL_ABI_VERSION}", 1)
        if state.flags & EXTERNAL_LAST:
            print(f"lqr_controller.py: answered {answered} states", file=sys.stderr)
            return 0

        k = gains.get(state.period_ns)
        if k is None:
            k = gains[state.period_ns] = lqr_gain(state.period_ns * 1e-9)[0]

        # The answer: echo seq and issued_ns, carry the token and the ABI version.
        command.state_seq = state.seq
        command.issued_ns = state.issued_ns
        command.torque_nm = torque(k, state)
        command.client_value = time.perf_counter_ns() - started
        command_pub.send_copy(command)
        # Optional: wakes the rig at once instead of at its next 50 µs poll.
        command_ready.notify()
        answered += 1


if __name__ == "__main__":
    sys.exit(main())
