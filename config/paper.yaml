# The paper scenario (N'Doye et al., Reduction of the Beam Pointing Error for Improved FSO Communication Link
# Performance, Sec. 2-5; docs/model.md) as a ROS 2 parameters file.
# Every node loads the '/**' section: ros2 run fso_ros <node> --ros-args --params-file config/paper.yaml
# Each value says its source: "paper" (section / table / equation) or "assumption" with the reason.
# Full table with allowed ranges: docs/parameters.md (generated from fso_ros/config.py).
/**:
  ros__parameters:
    channel:
      sigma2: 0.0380       # paper, Sec. 2.2 / 5: scintillation index sigma^2 = 0.0380
      tau_c: 0.1           # paper, Sec. 2.2: correlation time tau_c = 0.1 s
      I0: 4.0              # assumption: not given in the paper; 4.0 mm puts the open-loop beam at +2..+7 mm (Sec. 5.1), i.e. fitted to that range
      a_p: 1.0             # paper, Sec. 2.2: a^p = 1
      b_p: 1.0             # paper, Sec. 2.2: b^p = 1
      c_p: 1.0             # paper, Sec. 2.2: c^p = 1
      drift: paper         # paper, eqs. (2)/(3) as printed (stationary ln(x/I0) ~ N(+sigma^2, sigma^2)); 'lognormal' targets eq. (1)
      scheme: implicit     # paper, Sec. 2.2: "implicit Milstein scheme" (drift-implicit, one root solve per step)
    aperture:
      a_l: 0.995           # assumption: normalised a^l = 1 - k1 dT/gamma1 with k1/gamma1 = 5 1/s, dT = 1 ms (SI constants are not given)
      r_l: 0.01            # assumption: normalised r^l, stationary aperture std 0.1 mm
      c_l: 1.0             # paper, Sec. 2.3: c^l = 1
    link:
      d: 1.0               # assumption: positions are already in the receiver plane (the paper gives no distance)
    sampling:
      dt: 0.001            # assumption: not given in the paper; 1 ms = the 1 kHz sample rate, explicit scheme stays positive
    detector:
      radius: 0.25         # paper, Table 1: detector diameter 0.5 mm
      waist: 2.0           # assumption: beam larger than the detector (Sec. 3), 1/e^2 radius 2 mm
    synthesis:
      region_p: 2.0        # assumption: H holds on |x^p - x*| <= 2 mm (half the operating point)
      region_l: 1.0        # assumption: aperture region |x^l| <= 1 mm (10 stationary standard deviations)
      solver: CLARABEL     # assumption: cvxpy + Clarabel, an open-source interior-point SDP solver (project choice)
      delay_margin_target: 1  # assumption: the delay_aware loop tolerates one unknown extra sample of latency
      extra_latency_variance_factor: 4.0  # assumption: ... with var(y) at most 4x the minimum-variance reference
    feedback:
      latency_steps: 0     # assumption: ideal feedback link
      drop_probability: 0.0  # assumption: ideal feedback link
    control:
      open_loop: false     # run option: closed loop
      gain_source: delay_aware  # run option: predictor/LQ gain for the link latency, certified by Theorem 1 (min_epsilon: the LMI's optimum)
      fixed_gain: [0.275, -0.019]  # paper, Sec. 5.1: K = [0.275, -0.019] (used only with gain_source: fixed)
    run:
      seed: 1              # run option
      steps: 10000         # assumption: 10 s at 1 kHz
      mode: lockstep       # run option: deterministic lockstep
      executor: events     # measured (BENCHMARKS.md): EventsExecutor with spin_once timeouts is the fastest
      realtime_priority: 0  # run option: normal scheduling (no privileges); 1-98 = SCHED_FIFO loop threads
      middleware_niceness: 10  # measured (BENCHMARKS.md): DDS threads yield to the periodic loop
      lockstep_inputs: executor  # measured (BENCHMARKS.md): see the lockstep table for yield and wait
      watchdog_s: 1.0      # assumption: a node that serves no sample for 1 s (1,000 at 1 kHz) has stalled: exit 6
