# The case study of the paper's section 5.  Every key is documented in README.md
# ("Parameters").  Override one from the command line with --set KEY=VALUE, or
# replace this file with --params FILE.  These values are also the built-in
# defaults (tests/cli/test_config.py checks that the two agree).

seed: 0                  # root of every random stream (numpy SeedSequence)
spawn_key: []            # the run's place below the root: [] alone, [i] for seed i of a sweep
trials: 100              # trials per design; trial 0 runs u_0
N: 50                    # samples per trial
designs: [poilc, ptype, ddoilc, ddpilc]  # ILC laws to run, each to <out>/<design>.mcap
out: data/runs/paper     # run directory

plant:
  name: case_study       # a registered plant, or module:attribute
  x0: null               # initial state x_k(0); null = zeros
  bound: 1.0e+6          # |x(t)| or |y(t)| above this ends the design as diverged
  # plant.name: external -- a machine whose trials are measured and recorded (docs/rig.md):
  n: null                # measured states (0: outputs only); external only, as l and m
  l: null                # inputs
  m: null                # outputs
  dt: 1.0                # sample period, seconds (the grid a ROS 2 bag is resampled onto)

reference:
  name: case_study       # 0.8 sin(2 pi t/50) + 2 sin(2 pi t/25) + sin(2 pi t/10)

measurement:             # how `record` reads a ROS 2 bag of plant.name: external (a CSV names its columns)
  y: null                # {topic: /plant/y, field: data}: the outputs (required for a bag)
  x: null                # likewise the measured states, when plant.n > 0
  u: null                # likewise the applied input (optional; the trigger of start: input)
  start: input           # sample 0 at the first u message (input) or at start_time (time)
  start_time: null       # seconds on the bag's clock, for start: time
  clock: auto            # a message's time: header.stamp (header), receive time (log), auto: header if it has one
  max_gap: 2.5           # longest gap between messages a sample may be interpolated across, in periods
  u_tolerance: 1.0e-6    # a measured applied input must equal the logged one to this * max(1, |u|)

uncertainty:             # what makes a simulated trial unlike the last (docs/robustness.md); all off by default
  output_noise: 0.0      # std of Gaussian noise on the measured y(0..N): a number or one per output; fresh each trial
  repeating_disturbance: # d(t), the same every trial, added to the output or the state
    size: 0.0            # amplitude (sine) or std (random); 0 = off; a number for the whole key is this
    to: output           # output: y = h(x) + d | state: x(t+1) = f(x, u) + d
    signal: sine         # sine: size sin(2 pi t / period) | random: size N(0, 1), drawn once
    period: 20.0         # samples, for sine
  process_noise: 0.0     # std of Gaussian w(t) added to every state step: a number or one per state; fresh each trial
  x0_std: 0.0            # x_k(0) = plant.x0 + x0_std N(0, I): a number or one per state; fresh each trial
  drift: 0.0             # the plant's drift_parameter scaled by 1 + drift * k on trial k

update:                  # applied to every design's next input (docs/robustness.md); the defaults change nothing
  learning_rate: 1.0     # a_k: u_{k+1} = u_k + a_k Q du_k, du_k the change the design asks for
  decay_after: null      # from this trial on, a_k = learning_rate * decay_after / k; null = constant
  q_filter:
    cutoff: null         # zero-phase Butterworth low-pass (filtfilt), fraction of Nyquist in (0, 1); null = off
    order: 2
    target: update       # what is filtered -- update: u_k + a_k Q du_k | input: Q (u_k + a_k du_k)

initial_input:
  file: null             # .npy/.csv of shape (N,) or (N, l); null = draw U[low, high]
  low: -0.5
  high: 0.5

poilc:
  lifting:
    basis: tps           # tps | gaussian | polynomial | state
    n_centers: 10        # radial-basis centres drawn U[centers_low, centers_high]^n
    centers_low: -1.0
    centers_high: 1.0
    centers_file: null   # .npy/.csv of shape (n_centers, n) instead of drawing them
    sigma: 1.0           # gaussian bandwidth
    degree: 2            # polynomial: highest monomial degree
    include_state: true  # psi(x) starts with x itself
    constant: false      # append the constant observable 1
    delays: null         # null: lift the state x; d >= 1: lift [y(t)..y(t-d+1), u(t-1)..u(t-d+1)] (outputs only)
  window: current        # trials fed to EDMD: current | all | an integer w (the last w)
  rcond: null            # pseudo-inverse cut-off; null = max(shape) * eps
  alpha: 0.0             # EDMD Tikhonov (ridge) parameter >= 0; 0 = plain least squares
  rank: null             # EDMD truncated SVD: keep at most this many singular values (1 .. N_psi + l); null = rcond alone
  bad_model: fail        # on a rejected model: fail | keep_previous | stabilise (scale A's eigenvalues onto max_spectral_radius)
  max_spectral_radius: 10.0  # reject a fit whose A has a larger spectral radius
  max_condition: 1.0e+12     # reject a fit whose regressor [X1; U] is worse conditioned
  solver: exact          # exact (closed form, one SVD) | iteration (the paper's eqs. 40-41)
  Q: 1.0                 # error weight: a number (times I), a diagonal, or a full matrix
  R: 5.0                 # input-change weight, likewise
  gamma: 0.99            # discount, 0 < gamma < 1
  tol: 1.0e-10           # iteration: stop when L and P both change by <= tol (relative, Frobenius)
  max_iterations: 100000 # iteration: give up (the design fails) after this many
  gain_storage: auto     # log P_k, L_k in full, or only their digests (digest); auto: full up to N*m = 500

ptype:
  alpha: 0.02            # u_{k+1}(t) = u_k(t) + alpha e_k(t+1)

ddoilc:                  # data-driven norm-optimal ILC, lifted (eqs. 67-68)
  rho: 1.5
  lambda: 1.1
  eta: 1.5               # estimator step, 0 < eta < 2
  mu: 2.0
  phi0: 1.0              # Phi_0 = phi0 * I
  eps_reset: 1.0e-4      # reset a row when |diag| or ||DeltaU(t)|| <= eps_reset, or diag changes sign
  norm: spectral         # ||Phi_k|| in the law: spectral | frobenius

ddpilc:                  # data-driven predictive ILC, per time step (eqs. 60-65)
  q: 1.0
  r: 5.0
  eta: 0.01
  mu: 5.0                # the paper also lists mu = 2
  kappa: 0.01
  nu: 30.0
  gamma: 1.0
  n_p: 3                 # predictor order
  m: 2                   # prediction horizon of G^m
  G0: 1.0                # initial estimate and reset value of G_k(t)
  Gamma0: persistence    # persistence ([1, 0, .., 0]) | zero | a list of n_p values
  first: estimator       # first entry of G^m from the estimator | predictor
  eps_reset: 1.0e-4

analysis:                # the bound checks of analyse (docs/analysis.md)
  horizon: 100           # spans of up to this many trials computed exactly; longer ones bounded above

sweep:                   # python -m pipeline sweep (a run ignores this section)
  seeds: 8               # runs per grid point: child streams [0] .. [seeds-1] of the root seed
  grid: {}               # dotted key: [values]; one set of runs per point of their product
  out: data/sweeps/seeds # sweep directory: one run directory per seed (and grid point)
  workers: null          # local Dask cluster size; null = one worker per core
