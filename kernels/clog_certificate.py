"""The certified clog test: end a trial as clogged once its state provably only decays
(Protocol.clog_test = 'certified'; docs/design.md#outcomes).

The threshold test ends a clogged trial when max speed / g over the particles above
the exit falls below Protocol.clog_speed (1e-10).  Once an arch holds, the pile
relaxes towards a stable equilibrium x*, and there the dynamics are linear:

    (C + b L) dx/dt = -K (x - x*),  so  v(t) = sum_k a_k u_k exp(-lambda_k t),

with K the Hessian of the (conservative) contact, wall and gravity energy, positive
semi-definite at a stable equilibrium, and M = C + b L the SPD friction matrix
(kernels/stage.py): M^-1 K has real eigenvalues lambda_k >= 0, and the speeds
decay as a sum of exponentials, at the slowest rate lambda_min once the faster
modes have died out.  (The lagged solver's Jacobi sweep and the RK4 step are
other linear maps with the same fixed point; their decay is again a sum of
geometric sequences.)  The last four decades of that
decay, from 1e-6 g to 1e-10 g, cost most of a clogged trial's steps and change
nothing the trial records.  The certificate ends the trial at the first check at
which all of these hold (each bounds one way the rest of the run could change
the outcome):

1. **Slow.**  The clog metric m (the threshold test's max speed / g above the
   exit, at the same checks) is below CERT_SPEED = 1e-6.  The paper (Simulation
   Methods, after Hong et al. 2017) observes that below 1e-6 the speeds only decay
   and the particles never unclog; transient clogs that later unclog always keep a
   particle above it.  1e-6 g is below the paper's absolute 1e-6 for every g < 1.
2. **Geometric, at one rate.**  Over a window in which m fell CERT_DECADES = 2
   decades, m decreased at every check, no particle left the hopper, and the mean
   decay rates of the window's two halves (a decade each) agree within
   CERT_STEADY = 10 %: one exponential, the slowest mode of the linearised
   dynamics, carries the decay (a mix of modes decays faster early than late; a
   plateau or a rise resets the window; the approach to a saddle, the way a clog
   could still break, slows as its unstable mode takes over: a slower second
   half, then a rise).
3. **Nothing left to move.**  With the rate taken as CERT_RATE_SAFETY = 1/2 of the
   slower half's (lambda = min(r_a, r_b) / 2: a decay twice as slow as measured),
   each particle i still in the hopper can move at most s_i / lambda further
   (the geometric series of its speed s_i = max(|v_step|, |v_last|)), and that
   reach must be below CERT_REACH = 1e-3 of its radius (no contact or arch
   changes: the contact law and the arch finder, hopper/arch.py, see overlaps of
   the order of R, and a move 1e-3 R is within the linearisation) and below
   1 / CERT_EXIT_MARGIN = 1/10 of its height above the exit line y = 0 (no
   particle can still exit, so N and the set of particles left are final).
4. **Within the budget.**  At that rate the threshold test would fire,
   m exp(-lambda t) < clog_speed, before Protocol.max_time (the threshold run
   ends clogged, not as timeout).

Together: the run that the threshold test would continue keeps the same particles
in the hopper, moves none of them by more than 1e-3 R, and ends clogged; the
certificate ends it now.  Up to that check the two runs are the same run, step
for step (the certificate only reads the state), so a threshold run records where
the certificate would have fired (CERT_SHADOW), and one run validates it
(BENCHMARKS.md, "Certified clogs": outcome, N left and arch equal on every trial).

Every quantity here is read at the checks the threshold test makes (every step, or
every Protocol.check_every of distance fallen), from the state after the step, so
the decision depends on the trial's own trajectory only (batch invariance).
"""

import functools
import math
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions

CERT_OFF = 0
"""Certificate.mode: not evaluated."""
CERT_SHADOW = 1
"""Certificate.mode: evaluated and recorded (trial_steps_cert, ...), the trial runs
on to the threshold test (Protocol.clog_test = 'threshold')."""
CERT_END = 2
"""Certificate.mode: a trial ends as clogged when it holds (Protocol.clog_test = 'certified')."""

CERT_SPEED = 1.0e-6
"""Largest clog metric (max speed / g above the exit) at which the certificate may hold."""
CERT_DECADES = 2.0
"""Decades the metric must have fallen, monotonically, over the window."""
CERT_STEADY = 0.1
"""Largest relative difference of the decay rates of the window's two halves."""
CERT_RATE_SAFETY = 0.5
"""The decay rate assumed for the future: this fraction of the slower half's."""
CERT_REACH = 1.0e-3
"""Largest remaining displacement bound of a particle, in units of its radius."""
CERT_EXIT_MARGIN = 10.0
"""A particle's height above the exit line must exceed this many times its
remaining displacement bound."""

HALF_WINDOW = 10.0 ** (-0.5 * CERT_DECADES)
"""The metric's fall over half the window (1/10)."""


@functools.cache
def certificate_functions(scalar):
    """Warp struct and functions of the certificate for one scalar type."""
    vec2 = force_functions(scalar).vec2

    @wp.struct
    class Certificate:
        """The certificate's constants, its per-trial window (T,) and what it records.

        Times are since opening [b<R>/F0]; metrics are max speed / g [1]."""

        mode: int  # CERT_OFF, CERT_SHADOW or CERT_END
        n_per_trial: int  # N: trial t owns particle slots [t N, (t + 1) N)
        x: wp.array(dtype=vec2)  # committed positions [<R>], (P,)
        v_step: wp.array(dtype=vec2)  # the step's mean velocity [<R>/time], (P,)
        v_last: wp.array(dtype=vec2)  # the step's last stage velocity [<R>/time], (P,)
        radius: wp.array(dtype=scalar)  # [<R>], (P,)
        exited: wp.array(dtype=wp.int32)  # 1 once the centre fell below y = 0, (P,)
        trial_m_prev: wp.array(dtype=wp.float64)  # in/out: metric at the previous check, (T,)
        trial_t0: wp.array(dtype=wp.float64)  # in/out: window start time, (T,)
        trial_m0: wp.array(dtype=wp.float64)  # in/out: window start metric, (T,)
        trial_t1: wp.array(dtype=wp.float64)  # in/out: window middle time, < 0: not reached, (T,)
        trial_m1: wp.array(dtype=wp.float64)  # in/out: window middle metric, (T,)
        trial_n0: wp.array(dtype=wp.int32)  # in/out: particles in the hopper at the window start, (T,)
        trial_time_cert: wp.array(dtype=wp.float64)  # out: time of the first certified check, NaN: none, (T,)
        trial_steps_cert: wp.array(dtype=wp.int64)  # out: the trial's steps then, -1: none, (T,)
        trial_remaining_cert: wp.array(dtype=wp.int32)  # out: particles in the hopper then, -1: none, (T,)
        x_cert: wp.array(dtype=vec2)  # out: positions then [<R>], NaN for particles already out, (P,)

    @wp.func
    def window_rate(t: int, m: wp.float64, n_in: int, time: wp.float64, c: Certificate) -> wp.float64:
        """Advance trial t's window by one check (metric m, n_in particles in the
        hopper, at `time`) and return the decay rate lambda [1/time] to assume if
        conditions 1 and 2 of the module docstring hold now, else 0.

        The window starts afresh at any check where m did not decrease, is not
        positive and finite, or a particle left; it has two halves, each a fall of
        the metric by HALF_WINDOW.  Once both are complete it slides by one half,
        so a failed comparison is retried after every further half-window of decay."""
        m_prev = c.trial_m_prev[t]
        c.trial_m_prev[t] = m
        if not (m > wp.float64(0.0) and m < m_prev and n_in == c.trial_n0[t]):
            c.trial_t0[t] = time
            c.trial_m0[t] = m
            c.trial_t1[t] = wp.float64(-1.0)
            c.trial_n0[t] = n_in
            return wp.float64(0.0)
        half = wp.float64(HALF_WINDOW)
        t1 = c.trial_t1[t]
        if t1 < wp.float64(0.0):
            if m <= c.trial_m0[t] * half:
                c.trial_t1[t] = time
                c.trial_m1[t] = m
            return wp.float64(0.0)
        m1 = c.trial_m1[t]
        if m > m1 * half:
            return wp.float64(0.0)
        t0 = c.trial_t0[t]
        m0 = c.trial_m0[t]
        # mean rates of the halves, ln(fall) / duration [1/time]
        r_a = wp.log(m0 / m1) / (t1 - t0)
        r_b = wp.log(m1 / m) / (time - t1)
        c.trial_t0[t] = t1
        c.trial_m0[t] = m1
        c.trial_t1[t] = time
        c.trial_m1[t] = m
        if not (m < wp.float64(CERT_SPEED)):
            return wp.float64(0.0)
        if not (wp.abs(r_a - r_b) <= wp.float64(CERT_STEADY) * wp.max(r_a, r_b)):
            return wp.float64(0.0)
        return wp.float64(CERT_RATE_SAFETY) * wp.min(r_a, r_b)

    @wp.func
    def settled_in_place(t: int, rate: wp.float64, c: Certificate) -> int:
        """Condition 3: 1 if every particle of trial t still in the hopper has a
        remaining displacement bound s_i / rate below CERT_REACH R_i and below its
        height above the exit line / CERT_EXIT_MARGIN, else 0."""
        for i in range(t * c.n_per_trial, (t + 1) * c.n_per_trial):
            if c.exited[i] == 0:
                s = wp.max(wp.length(c.v_step[i]), wp.length(c.v_last[i]))
                reach = wp.float64(s) / rate
                if not (reach < wp.float64(CERT_REACH) * wp.float64(c.radius[i])):
                    return 0
                if not (wp.float64(CERT_EXIT_MARGIN) * reach < wp.float64(c.x[i][1])):
                    return 0
        return 1

    @wp.func
    def record(t: int, time: wp.float64, steps: wp.int64, n_in: int, c: Certificate):
        """Keep the first certified check of trial t: time, steps, N and positions."""
        c.trial_time_cert[t] = time
        c.trial_steps_cert[t] = steps
        c.trial_remaining_cert[t] = n_in
        nan = scalar(wp.nan)
        for i in range(t * c.n_per_trial, (t + 1) * c.n_per_trial):
            if c.exited[i] == 0:
                c.x_cert[i] = c.x[i]
            else:
                c.x_cert[i] = vec2(nan, nan)

    @wp.func
    def certify(
        t: int,
        m: wp.float64,
        n_in: int,
        time: wp.float64,
        steps: wp.int64,
        max_time: wp.float64,
        clog_speed: wp.float64,
        c: Certificate,
    ) -> int:
        """At a check of flowing trial t (metric m, n_in particles in the hopper,
        `time` since opening, `steps` so far): 1 if the certificate holds here for
        the first time (recorded), else 0.  Once it has held, a shadowed trial
        (CERT_SHADOW) is not tested again."""
        if c.trial_steps_cert[t] >= wp.int64(0):
            return 0
        rate = window_rate(t, m, n_in, time, c)
        if rate <= wp.float64(0.0):
            return 0
        # condition 4: m exp(-rate T) < clog_speed within the time left
        if not (time + wp.log(m / clog_speed) / rate < max_time):
            return 0
        if settled_in_place(t, rate, c) == 0:
            return 0
        record(t, time, steps, n_in, c)
        return 1

    @wp.kernel
    def window_probe(
        metric: wp.array(dtype=wp.float64),  # (S,) the metric at successive checks
        times: wp.array(dtype=wp.float64),  # (S,) their times [b<R>/F0]
        n_in: wp.array(dtype=wp.int32),  # (S,) particles in the hopper at each
        c: Certificate,  # one trial's window (T = 1)
        rate: wp.array(dtype=wp.float64),  # out: (S,) window_rate at each check
    ):
        """window_rate over a given sequence of checks of one trial (tests)."""
        for k in range(metric.shape[0]):
            rate[k] = window_rate(0, metric[k], n_in[k], times[k], c)

    return SimpleNamespace(
        Certificate=Certificate,
        window_rate=window_rate,
        settled_in_place=settled_in_place,
        certify=certify,
        window_probe=window_probe,
    )


def initial_window(T: int) -> dict[str, tuple[float, str]]:
    """Fresh values of the per-trial certificate arrays: name -> (value, dtype name)."""
    return {
        "trial_m_prev": (math.inf, "float64"),
        "trial_t0": (0.0, "float64"),
        "trial_m0": (math.inf, "float64"),
        "trial_t1": (-1.0, "float64"),
        "trial_m1": (math.inf, "float64"),
        "trial_n0": (-1, "int32"),
        "trial_time_cert": (math.nan, "float64"),
        "trial_steps_cert": (-1, "int64"),
        "trial_remaining_cert": (-1, "int32"),
    }
