"""One table of test tolerances, each with its reason (every test tolerance lives here)."""

#: Closed-form Riccati values against closed forms: float64 round-off of a CARE solve.
RICCATI_CLOSED_FORM = 1e-10

#: Optimal design from IPOPT at tol=1e-10 against a closed form: 1e-7 on ρ*, 1e-8 on J*.
RHO_STAR = 1e-7
J_STAR = 1e-8

#: Central finite differences with h = 1e-5 on smooth float64 functions: O(h²) truncation
#: plus O(ε/h) round-off, about 1e-9 relative; 1e-6 leaves margin.
FD_GRADIENT_RTOL = 1e-6

#: Agreement of the torch (vmap) and CasADi evaluations of one problem in float64.
BACKEND_AGREEMENT = 1e-12

#: Residual of an exact quadratic value function: round-off only.
EXACT_RESIDUAL = 1e-10

#: Monte Carlo moments with 200k samples: about 4 standard errors.
MONTE_CARLO_MOMENT = 1e-2

#: A bounded problem whose value function lies in the Galerkin span (saturated_quartic): the
#: projected equations hold exactly at its coefficients, so ρ* and J* agree to IPOPT's
#: tolerance and round-off (measured 1.6e-11); the requirement is 1e-4.
BOUNDED_GALERKIN_EXACT_RTOL = 1e-8

#: planar_saturated (clip): Galerkin against the open-loop optimum with the box constraint. The
#: clipped law's V has a Hessian that jumps where the bound starts to bind, so its polynomial
#: converges slowly (J within 0.2% at degrees 10–18); 0.3% is the required agreement.
BOUNDED_PLANAR_J_RTOL = 3e-3

#: The open-loop optimum from one state of the saturated load-positioning plant on the default
#: grid (50 intervals of [0, 10]) against 200: Hermite–Simpson's error, measured 2e-5 (a solve
#: that stops at a spurious stationary point is off by a factor of 200).
TRAJOPT_GRID_RTOL = 1e-4

#: load_positioning_sized: dJ/dF_max at the open-loop reference's F_max* = 31.01 (trajopt from
#: ω's 6⁴ Gauss nodes). J's curvature in F_max is about 0.094 per unit², so 0.0094 places F_max*
#: within 0.3% (Galerkin-10 measured +0.0039, F_max* −0.16%; Galerkin-8's −0.029 would fail).
SIZING_SLOPE_ATOL = 0.0094
SIZING_REFERENCE_F_MAX = 31.01
#: Nested Galerkin-10's F_max* on load_positioning_sized (2026-12-22, acceptable, J = 393.940,
#: trajopt's J at that design 394.001, −0.015%), against which Algorithm 1 must agree within 1%
#: (seeds 0-2 measured −0.15, −0.24, −0.41%).
SIZING_GALERKIN_F_MAX = 30.960
SIZING_AGREEMENT_RTOL = 1e-2

#: Float64 round-off of one solve (relative).
ROUNDOFF = 1e-12

#: A PINN solve with the L-BFGS finish against the Riccati value (stochastic LQR, d = 3): the
#: finish stops at a relative HJB residual of 0.2%; measured 0.045% (V̂) and 0.08% (control)
#: after 300 Adam epochs and 25 L-BFGS iterations, 2026-12-21.
FINISHED_VALUE_RTOL = 2e-3
#: A network refined by the finish at a design it was not trained at (mixed_quartic d = 3,
#: trained 600 epochs at ρ = 1, refined at 1.05): the finish stops at a relative HJB residual of
#: 0.2%; V̂'s error against the closed form measured 0.97% before, 0.34% after, 2026-12-24.
REFINED_VALUE_RTOL = 5e-3

#: The noisy oscillator's J at ρ = 0.69 from the finite-difference reference (Kushner's upwind
#: scheme with policy iteration): grid means 2.29069, 2.27748, 2.26995 at h = 0.04, 0.02, 0.01,
#: first order; extrapolated 2.2605–2.2630 (ratio of differences 0.57 or the ideal 0.5); the
#: midpoint. The requirement is J within 0.5%, which also covers the extrapolation's spread (0.06%).
NOISY_OSCILLATOR_J_069 = 2.2617
NOISY_OSCILLATOR_J_RTOL = 5e-3

#: The exported controller (CasADi function or compiled C) against the library's u and V in
#: float64: the same operations in another order, so round-off (the requirement is 1e-12; measured
#: 0 for Galerkin, which evaluates the same CasADi expression, and 1e-16 for Riccati).
EXPORT_FLOAT64_RTOL = 1e-12
#: Its realised cost in the library's deterministic closed loop: the ODE integrator's
#: adaptive steps react to round-off in u, so 1e-9 (the required tolerance).
EXPORT_CLOSED_LOOP_RTOL = 1e-9
#: The ONNX export in float32 against the library's float64 (the required tolerance).
EXPORT_FLOAT32_RTOL = 1e-5

#: Planar's optimal design, Galerkin degree 10 (trajopt, converged: 2.1282).
PLANAR_RHO_STAR = 2.1274

#: The nested PINN run on planar (IPOPT on ρ, a PINN solve per design, then the polish): its
#: design within 0.005 of planar's optimum, the tolerance the results page states (about 4×
#: the spread of Algorithm 1's seeds and the distance between Galerkin-10 and trajopt).
NESTED_PINN_RHO_ATOL = 5e-3


# test_closed_form_nonlinear.py

#: V* lies in the degree-2 span, so Galerkin meets it up to quadrature and round-off.
CLOSED_FORM_GALERKIN_RTOL = 1e-9

#: A PINN inner solve at a fixed ρ (4000 epochs): relative L² error of V̂, and of u, which
#: takes V̂'s gradient and so carries about three times its error.
CLOSED_FORM_PINN_VALUE_RTOL = 0.01
CLOSED_FORM_PINN_CONTROL_RTOL = 0.03


# test_front.py

#: Galerkin degree 8 (the planar default) against degree 10's optimum: the basis truncation,
#: measured 2.1251 against 2.1274.
PLANAR_DEGREE_8_RHO_ATOL = 5e-3

#: Algorithm 1 with the defaults on planar: within 0.01 of the optimum, the results page's
#: tolerance (seeds 0–4 measured 2.1275–2.1286).
ALGORITHM_1_PLANAR_RHO_ATOL = 1e-2

#: planar_saturated's optimum by the open-loop baseline with the box constraint (converged).
PLANAR_SATURATED_RHO_STAR = 2.1581
#: Galerkin's bounded planar design against it: the required 0.005 (measured 2.1595, +0.0014).
BOUNDED_PLANAR_RHO_ATOL = 5e-3


# test_galerkin.py

#: Galerkin's planar optima by degree against the published table, given to 3 decimals.
GALERKIN_TABLE_TOL = 0.003

#: Galerkin with a degree-2 basis contains the exact quadratic V of the stochastic LQR;
#: the quadrature is exact for it, so only round-off remains (1e-8 relative).
EXACT_IN_SPAN_RTOL = 1e-8


# test_galerkin_exact.py

#: Exact and tensor integration of the same polynomial problem: both exact, so they agree to round-off.
EXACT_VS_TENSOR_RTOL = 1e-10


# test_pinn.py

#: The relative L² difference of V on a grid between the PINN and Galerkin (degree 10): the
#: agreement CI asserts between the two solvers.
PINN_GALERKIN_AGREEMENT_RTOL = 0.03


# test_selfcheck.py

#: An accurate V̂ (Galerkin degree 10 on planar: V within 0.02% of trajopt's converged
#: optimum) realises its prediction to the integrator's and the truncation's accuracy.
SELFCHECK_ACCURATE_AGREEMENT = 2e-3


# test_simulate.py

#: DOP853 at rtol 1e-10 on an exponentially stable linear closed loop, Gauss nodes exact for
#: the quadratic x0ᵀPx0: round-off and integrator error only.
LQ_CLOSED_LOOP_RTOL = 1e-7

#: Trajopt's Hermite–Simpson controls replayed by an adaptive integrator (linear
#: interpolation between the grid points): the collocation error, measured 2e-6.
OPEN_LOOP_REPLAY_RTOL = 1e-4


# test_stochastic_exit.py

#: Exact integration of a V in the basis: round-off, amplified by the basis's conditioning.
STOCHASTIC_EXIT_EXACT_RTOL = 1e-8

#: Algorithm 1's design on the stochastic closed form, the required 0.5% in ρ.
STOCHASTIC_EXIT_PINN_RHO_RTOL = 0.005


# test_trajopt.py

#: Planar trajopt against the degree-10 Galerkin optimum, in ρ* and J*: Galerkin-10's own
#: truncation (ρ* 2.1274 against trajopt's converged 2.1282) is well inside.
TRAJOPT_PLANAR_RHO_TOL = 0.005
TRAJOPT_PLANAR_J_TOL = 0.005

#: Hermite–Simpson with 50 graded intervals on [0, 10] against the exact LQR cost of an
#: LQ problem (deterministic: open loop = closed loop); measured 1e-7 relative.
TRAJOPT_LQ_RTOL = 1e-5

#: RK4 shooting with 150 piecewise-constant controls on [0, 3]: measured 4e-6 relative.
TRAJOPT_SHOOTING_RTOL = 1e-4
