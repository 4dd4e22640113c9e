//! Helpers shared by the environment tests: bit patterns of observations, driving a task's
//! scripted expert while recording what it did, and the two halves of the expert's keypose
//! contract (keyposes are stops; the gripper changes only while stopped). Not every helper
//! is used without the `python` feature (main.rs allows `dead_code`).

use segbench_core::{Action, Env, Expert, Observation};

/// The exact bit patterns of `v`, so comparisons are bit-exact (NaN-safe, no tolerance).
pub fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// One expert episode.
pub struct Episode {
    pub success: bool,
    pub steps: usize,
    /// The observation after reset and after every step.
    pub obs: Vec<Observation>,
    pub actions: Vec<Action>,
    /// The expert's plan as it stood at the end (after any re-plan).
    pub keyposes: Vec<Action>,
    /// (observation bits, simulator-state bits) after every step.
    pub trace: Vec<(Vec<u32>, Vec<u32>)>,
}

/// Runs `expert` in `env` (already reset to `obs`) for up to `limit` steps; `tamper` may edit
/// the observation the expert sees (not the env's).
pub fn drive(
    env: &mut dyn Env,
    mut expert: Box<dyn Expert>,
    mut obs: Observation,
    limit: usize,
    tamper: &dyn Fn(&mut Observation),
) -> Episode {
    let mut ep = Episode {
        success: false,
        steps: 0,
        obs: vec![obs.clone()],
        actions: Vec::new(),
        keyposes: Vec::new(),
        trace: Vec::new(),
    };
    for _ in 0..limit {
        let mut seen = obs.clone();
        tamper(&mut seen);
        let a = expert.act(&seen).unwrap();
        let s = env.step(&a).unwrap();
        ep.actions.push(a);
        ep.steps += 1;
        ep.trace.push((bits(&s.obs.state), bits(&env.sim_state())));
        obs = s.obs;
        ep.obs.push(obs.clone());
        if s.terminated || s.truncated {
            ep.success = s.success;
            break;
        }
    }
    ep.keyposes = expert.planned_keyposes();
    ep
}

/// Resets `env` with `seed` and runs its expert for up to `limit` steps.
pub fn run_expert(env: &mut dyn Env, seed: u64, limit: usize) -> Episode {
    let obs = env.reset(seed).unwrap();
    let expert = env.expert().expect("task has an expert");
    drive(env, expert, obs, limit, &|_| {})
}

/// Asserts every keypose in `keyposes` is a stop: `at(action, keypose)` holds for at least 3
/// consecutive actions (arrival plus the expert's 2-step dwell), which is what keypose
/// extraction looks for.
pub fn assert_keyposes_held(
    what: &str,
    actions: &[Action],
    keyposes: &[Action],
    at: impl Fn(&Action, &Action) -> bool,
) {
    for k in keyposes {
        let on: Vec<bool> = actions.iter().map(|a| at(a, k)).collect();
        let longest = on.split(|&x| !x).map(<[bool]>::len).max().unwrap_or(0);
        assert!(longest >= 3, "{what}: keypose {k:?} held {longest} steps");
    }
}

/// Asserts the commanded gripper changes only between two actions with the same pose.
pub fn assert_gripper_toggles_only_while_stopped(what: &str, actions: &[Action]) {
    for w in actions.windows(2) {
        if w[0].gripper() != w[1].gripper() {
            assert_eq!(
                w[0].pos(),
                w[1].pos(),
                "{what}: gripper changed while moving"
            );
            assert_eq!(
                w[0].quat(),
                w[1].quat(),
                "{what}: gripper changed while turning"
            );
        }
    }
}
