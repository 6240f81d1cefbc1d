//! The structured solver against clarabel (a general sparse conic solver) on random QPs of the
//! NMPC's shape, and on infeasible ones.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};

use super::*;

/// A small deterministic generator (`SplitMix64`), so the random QPs are the same every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// A random `n × n` PSD matrix `MᵀM / n + 1e-3 I` (state and input blocks with coupling).
fn random_joint_psd(rng: &mut Rng, n: usize) -> Vec<Vec<f64>> {
    let m: Vec<Vec<f64>> = (0..n)
        .map(|_| (0..n).map(|_| rng.next()).collect())
        .collect();
    (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    let v = (0..n).map(|r| m[r][i] * m[r][j]).sum::<f64>() / n as f64;
                    v + if i == j { 1e-3 } else { 0.0 }
                })
                .collect()
        })
        .collect()
}

/// A random PSD matrix `MᵀM / C + diag`.
fn random_psd<const N: usize>(rng: &mut Rng, diag: f64) -> Mat<N, N> {
    let m: Mat<N, N> = std::array::from_fn(|_| std::array::from_fn(|_| rng.next()));
    let mut out = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..N {
            out[i][j] = (0..N).map(|r| m[r][i] * m[r][j]).sum::<f64>() / N as f64;
        }
        out[i][i] += diag;
    }
    out
}

/// A random QP of the NMPC's shape whose bounds a known trajectory satisfies with some margin,
/// and which binds many of them (the unconstrained optimum is pushed outside).
fn random_feasible<const NX: usize, const NU: usize>(seed: u64, horizon: usize) -> OcpQp<NX, NU> {
    let mut rng = Rng(seed);
    let x0 = std::array::from_fn(|_| rng.next());
    let mut qp = OcpQp::new(horizon, x0);
    let mut x = x0;
    for k in 0..horizon {
        let mut s = Stage::<NX, NU> {
            a: std::array::from_fn(|i| {
                std::array::from_fn(|j| f64::from(u8::from(i == j)) + 0.05 * rng.next())
            }),
            b: std::array::from_fn(|_| std::array::from_fn(|_| 0.3 * rng.next())),
            c: std::array::from_fn(|_| 0.1 * rng.next()),
            q: std::array::from_fn(|_| 5.0 * rng.next()),
            r: std::array::from_fn(|_| 5.0 * rng.next()),
            ..Stage::default()
        };
        // The stage Hessian [Q Sᵀ; S R] as one PSD matrix, so S couples state and input.
        let joint = random_joint_psd(&mut rng, NX + NU);
        for i in 0..NX + NU {
            for j in 0..NX + NU {
                let v = joint[i][j];
                match (i < NX, j < NX) {
                    (true, true) => s.q_xx[i][j] = v,
                    (false, true) => s.s_ux[i - NX][j] = v,
                    (false, false) => s.r_uu[i - NX][j - NX] = v,
                    (true, false) => {}
                }
            }
        }
        // The feasible trajectory's input, and bounds around it (some one-sided, some absent).
        let u: [f64; NU] = std::array::from_fn(|_| 0.5 * rng.next());
        for i in 0..NU {
            s.u_lo[i] = u[i] - 0.3 - 0.2 * rng.next().abs();
            s.u_hi[i] = u[i] + 0.3 + 0.2 * rng.next().abs();
        }
        if k > 0 {
            for i in 0..NX {
                match i % 3 {
                    0 => {
                        s.x_lo[i] = x[i] - 0.2 - rng.next().abs();
                        s.x_hi[i] = x[i] + 0.2 + rng.next().abs();
                    }
                    1 => s.x_hi[i] = x[i] + 0.2 + rng.next().abs(),
                    _ => {}
                }
            }
        }
        let ax = mat_vec(&s.a, &x);
        let bu = mat_vec(&s.b, &u);
        x = std::array::from_fn(|i| ax[i] + bu[i] + s.c[i]);
        qp.stages[k] = s;
    }
    qp.terminal.q_xx = random_psd(&mut rng, 1.0);
    qp.terminal.q = std::array::from_fn(|_| rng.next());
    for i in (0..NX).step_by(2) {
        qp.terminal.x_lo[i] = x[i] - 0.5;
        qp.terminal.x_hi[i] = x[i] + 0.5;
    }
    qp
}

/// Where clarabel's stacked variables `(u_0, x_1, u_1, …, x_N)` put each stage's: `u_k` at
/// `k (NX + NU)`, `x_{k+1}` after it.
#[derive(Clone, Copy)]
struct Stacking {
    stage: usize,
    nu: usize,
}

impl Stacking {
    fn of<const NX: usize, const NU: usize>() -> Self {
        Self {
            stage: NX + NU,
            nu: NU,
        }
    }
    fn u(self, k: usize) -> usize {
        k * self.stage
    }
    fn x(self, k: usize) -> usize {
        (k - 1) * self.stage + self.nu
    }
}

/// What clarabel finds for `qp`: its status, objective and the stacked `(u_0, x_1, u_1, …, x_N)`.
fn clarabel<const NX: usize, const NU: usize>(qp: &OcpQp<NX, NU>) -> (SolverStatus, f64, Vec<f64>) {
    let (p, lin, constant) = clarabel_cost(qp);
    let (a, b, dynamics_rows) = clarabel_constraints(qp);
    let cones: [SupportedConeT<f64>; 2] = [
        ZeroConeT(dynamics_rows),
        NonnegativeConeT(b.len() - dynamics_rows),
    ];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .build()
        .unwrap();
    let mut solver = DefaultSolver::new(&p, &lin, &a, &b, &cones, settings).unwrap();
    solver.solve();
    let s = &solver.solution;
    (s.status, s.obj_val + constant, s.x.clone())
}

/// The objective in clarabel's form: the upper triangle of `P`, the linear term and the constant
/// (`x_0` is given, so its own terms are constant and its cross term with `u_0` linear).
fn clarabel_cost<const NX: usize, const NU: usize>(
    qp: &OcpQp<NX, NU>,
) -> (CscMatrix<f64>, Vec<f64>, f64) {
    let n = qp.stages.len();
    let nv = n * (NX + NU);
    let at = Stacking::of::<NX, NU>();
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    let mut lin = vec![0.0; nv];
    let mut constant = 0.0;
    let mut push_block = |rows: usize, cols: usize, m: &dyn Fn(usize, usize) -> f64, r0, c0| {
        for i in 0..rows {
            for j in 0..cols {
                let (r, c) = (r0 + i, c0 + j);
                if r <= c && m(i, j) != 0.0 {
                    pi.push(r);
                    pj.push(c);
                    pv.push(m(i, j));
                }
            }
        }
    };
    for (k, s) in qp.stages.iter().enumerate() {
        push_block(NU, NU, &|i, j| s.r_uu[i][j], at.u(k), at.u(k));
        for i in 0..NU {
            lin[at.u(k) + i] += s.r[i];
        }
        if k == 0 {
            let sx = mat_vec(&s.s_ux, &qp.x0);
            for i in 0..NU {
                lin[at.u(0) + i] += sx[i];
            }
            constant += 0.5 * quad_form(&s.q_xx, &qp.x0) + dot(&s.q, &qp.x0);
        } else {
            push_block(NX, NX, &|i, j| s.q_xx[i][j], at.x(k), at.x(k));
            // S couples u_k (rows) and x_k (columns); x_k comes before u_k in the stacking.
            push_block(NX, NU, &|i, j| s.s_ux[j][i], at.x(k), at.u(k));
            for i in 0..NX {
                lin[at.x(k) + i] += s.q[i];
            }
        }
    }
    push_block(NX, NX, &|i, j| qp.terminal.q_xx[i][j], at.x(n), at.x(n));
    for i in 0..NX {
        lin[at.x(n) + i] += qp.terminal.q[i];
    }
    let p = CscMatrix::new_from_triplets(nv, nv, pi, pj, pv);
    (p, lin, constant)
}

/// The constraints in clarabel's form `A z + s = b`: the dynamics (the zero cone's rows, their
/// count returned too), then the finite bounds (the nonnegative cone's).
fn clarabel_constraints<const NX: usize, const NU: usize>(
    qp: &OcpQp<NX, NU>,
) -> (CscMatrix<f64>, Vec<f64>, usize) {
    let n = qp.stages.len();
    let nv = n * (NX + NU);
    let at = Stacking::of::<NX, NU>();
    let (mut ai, mut aj, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, s) in qp.stages.iter().enumerate() {
        // x_{k+1} − A x_k − B u_k = c  ⇔  A x_k + B u_k − x_{k+1} + s = −c, s = 0.
        let ax0 = mat_vec(&s.a, &qp.x0);
        for i in 0..NX {
            let row = b.len();
            for j in 0..NX {
                if k > 0 && s.a[i][j] != 0.0 {
                    ai.push(row);
                    aj.push(at.x(k) + j);
                    av.push(s.a[i][j]);
                }
            }
            for j in 0..NU {
                ai.push(row);
                aj.push(at.u(k) + j);
                av.push(s.b[i][j]);
            }
            ai.push(row);
            aj.push(at.x(k + 1) + i);
            av.push(-1.0);
            b.push(-s.c[i] - if k == 0 { ax0[i] } else { 0.0 });
        }
    }
    let dynamics_rows = b.len();
    let mut bound = |col: usize, lo: f64, hi: f64| {
        if lo.is_finite() {
            ai.push(b.len());
            aj.push(col);
            av.push(-1.0);
            b.push(-lo);
        }
        if hi.is_finite() {
            ai.push(b.len());
            aj.push(col);
            av.push(1.0);
            b.push(hi);
        }
    };
    for (k, s) in qp.stages.iter().enumerate() {
        for i in 0..NU {
            bound(at.u(k) + i, s.u_lo[i], s.u_hi[i]);
        }
        if k > 0 {
            for i in 0..NX {
                bound(at.x(k) + i, s.x_lo[i], s.x_hi[i]);
            }
        }
    }
    for i in 0..NX {
        bound(at.x(n) + i, qp.terminal.x_lo[i], qp.terminal.x_hi[i]);
    }
    let a = CscMatrix::new_from_triplets(b.len(), nv, ai, aj, av);
    (a, b, dynamics_rows)
}

/// Our solution stacked like clarabel's variables.
fn stacked<const NX: usize, const NU: usize>(sol: &QpSolution<NX, NU>) -> Vec<f64> {
    let mut out = Vec::new();
    for k in 0..sol.u.len() {
        out.extend(sol.u[k]);
        out.extend(sol.x[k + 1]);
    }
    out
}

fn check_against_clarabel<const NX: usize, const NU: usize>(seeds: std::ops::Range<u64>) {
    let mut active_total = 0;
    for seed in seeds {
        let qp = random_feasible::<NX, NU>(seed, 20);
        let ours = solve(&qp, &QpSettings::default());
        assert_eq!(
            ours.status,
            QpStatus::Solved,
            "seed {seed}: after {} iterations",
            ours.iterations
        );
        let (status, objective, theirs) = clarabel(&qp);
        assert_eq!(status, SolverStatus::Solved, "seed {seed}");
        let our_objective = qp.objective(&ours.x, &ours.u);
        let scale = objective.abs().max(1.0);
        assert!(
            (our_objective - objective).abs() <= 1e-6 * scale,
            "seed {seed}: objective {our_objective} vs clarabel {objective}"
        );
        let z = stacked(&ours);
        let size = theirs.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        let worst = z
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-6 * size,
            "seed {seed}: solutions differ by {worst}"
        );
        assert!(qp.bound_violation(&ours.x, &ours.u) <= 1e-8);
        // The problems are meant to bind bounds; count how many are active at the optimum.
        active_total += ours
            .u
            .iter()
            .zip(&qp.stages)
            .map(|(u, s)| {
                (0..NU)
                    .filter(|&i| (u[i] - s.u_lo[i]).abs() < 1e-6 || (u[i] - s.u_hi[i]).abs() < 1e-6)
                    .count()
            })
            .sum::<usize>();
    }
    assert!(
        active_total > 0,
        "no bound was active: the test proves little"
    );
}

#[test]
fn matches_clarabel_on_random_tracking_shaped_qps() {
    check_against_clarabel::<17, 4>(0..12);
}

#[test]
fn matches_clarabel_on_random_contouring_shaped_qps() {
    check_against_clarabel::<19, 5>(100..112);
}

#[test]
fn reports_an_unreachable_bound_as_infeasible() {
    for seed in 0..4 {
        let mut qp = random_feasible::<17, 4>(seed, 20);
        // x_1's first component must exceed anything the bounded input can reach from x0.
        let s = &qp.stages[0];
        let reach = mat_vec(&s.a, &qp.x0)[0]
            + s.c[0]
            + (0..4)
                .map(|j| s.b[0][j].abs() * s.u_lo[j].abs().max(s.u_hi[j].abs()))
                .sum::<f64>();
        qp.stages[1].x_lo[0] = reach + 1.0;
        qp.stages[1].x_hi[0] = reach + 2.0;
        let ours = solve(&qp, &QpSettings::default());
        assert_eq!(ours.status, QpStatus::Infeasible, "seed {seed}");
        let (status, _, _) = clarabel(&qp);
        assert_eq!(status, SolverStatus::PrimalInfeasible, "seed {seed}");
    }
}

#[test]
fn an_unconstrained_qp_is_solved_by_one_riccati_pass() {
    let mut qp = random_feasible::<17, 4>(7, 20);
    for s in &mut qp.stages {
        s.x_lo.fill(f64::NEG_INFINITY);
        s.x_hi.fill(f64::INFINITY);
        s.u_lo.fill(f64::NEG_INFINITY);
        s.u_hi.fill(f64::INFINITY);
    }
    qp.terminal.x_lo.fill(f64::NEG_INFINITY);
    qp.terminal.x_hi.fill(f64::INFINITY);
    let ours = solve(&qp, &QpSettings::default());
    assert_eq!((ours.status, ours.iterations), (QpStatus::Solved, 1));
    let (_, objective, theirs) = clarabel(&qp);
    assert!((qp.objective(&ours.x, &ours.u) - objective).abs() < 1e-7 * objective.abs().max(1.0));
    let worst = stacked(&ours)
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "{worst}");
}
