//! What the usage-weighted end-effector sensitivity (the study's appendix B) needs from each
//! episode, measured while it runs: for every control step t and arm joint j,
//! `max over the gripper probe sites s of ‖J_s(q_t)[:, j]‖`, the norm of the joint's column of
//! the site's translational Jacobian, averaged over the episode's steps. The orchestrator
//! combines it with joint usage (`faultgrid_orchestrator::analysis`).
//!
//! The probe sites G are every site of the gripper: the sites whose name shares the tracked
//! end-effector site's prefix (`gripper0_` in robosuite's Panda: the grip site, the force-torque
//! frame and the three axis markers 10 cm out along the hand's x, y and z). The markers off the
//! hand's axis are what make a wrist roll (j6) move a probe at all.

use faultgrid_env::LiberoEnv;
use mujoco_rs::mujoco_c::mjtObj;

/// The gripper's probe sites of `env`'s model (always at least the end-effector site).
pub fn probe_sites(env: &LiberoEnv) -> Vec<usize> {
    let sim = env.sim();
    let eef = &env.task().meta.robot.eef_site;
    let prefix = match eef.find('_') {
        Some(i) => &eef[..=i],
        None => eef.as_str(),
    };
    let mut sites: Vec<usize> = (0..sim.m().nsite as usize)
        .filter(|&s| {
            sim.name(mjtObj::mjOBJ_SITE, s)
                .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    if sites.is_empty() {
        sites.extend(sim.id(mjtObj::mjOBJ_SITE, eef).ok());
    }
    sites
}

/// Accumulates the per-step maximum Jacobian column norms over an episode.
#[derive(Debug, Clone)]
pub struct JacobianProbe {
    sites: Vec<usize>,
    dofs: [usize; 7],
    jacp: Vec<f64>,
    jacr: Vec<f64>,
    sum: [f64; 7],
    steps: u32,
}

impl JacobianProbe {
    /// A probe for `env`'s gripper sites and arm joints.
    pub fn new(env: &LiberoEnv) -> JacobianProbe {
        let nv = env.sim().m().nv as usize;
        JacobianProbe {
            sites: probe_sites(env),
            dofs: env.arm_dofs(),
            jacp: vec![0.0; 3 * nv],
            jacr: vec![0.0; 3 * nv],
            sum: [0.0; 7],
            steps: 0,
        }
    }

    /// `max_s ‖J_s[:, j]‖` for every arm joint j at `env`'s current state (m/rad).
    pub fn column_norms(&mut self, env: &LiberoEnv) -> [f64; 7] {
        let sim = env.sim();
        let nv = self.jacp.len() / 3;
        let mut best = [0.0f64; 7];
        for &s in &self.sites {
            sim.jac_site(s, &mut self.jacp, &mut self.jacr);
            for (b, &d) in best.iter_mut().zip(&self.dofs) {
                let col = (0..3).map(|r| self.jacp[r * nv + d].powi(2)).sum::<f64>();
                *b = b.max(col.sqrt());
            }
        }
        best
    }

    /// Adds the current state as one step.
    pub fn sample(&mut self, env: &LiberoEnv) {
        let norms = self.column_norms(env);
        for (s, n) in self.sum.iter_mut().zip(norms) {
            *s += n;
        }
        self.steps += 1;
    }

    /// The mean over the sampled steps (zeros before the first).
    pub fn mean(&self) -> [f64; 7] {
        let n = f64::from(self.steps.max(1));
        self.sum.map(|s| s / n)
    }
}
