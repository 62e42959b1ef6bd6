//! A misbehaving actor for the fault-tolerance tests: it samples a built-in environment
//! correctly, then damages batches on their way out, through the `actor` library's public
//! API (`serve::connect`, `runtime::run_actor` over a wrapped transport).
//!
//! Called by the launcher like any actor (`--run-id ID --actor-id N --config FILE`). Two
//! environment variables choose the damage:
//!
//! * `COPS_FAULTS=each-once`: the first seven batches each carry one fault (wrong protocol
//!   version, wrong spec hash, lengths that do not add up, an action out of range, a NaN
//!   reward, a stale policy version, a behaviour probability that disagrees), each on an
//!   (iteration, slot) not damaged before, then all is well. `COPS_FAULTS=nan-slot-0`: every batch of slot 0 has a NaN reward.
//! * `COPS_FAULTY_ACTORS=0,2`: which actor ids misbehave (default: all).

use std::collections::{HashSet, VecDeque};
use std::process::ExitCode;
use std::time::Duration;

use cops::actor::runtime::{ActorTimeouts, run_actor};
use cops::actor::sampler::SlotSampler;
use cops::actor::serve::{ServeOptions, connect};
use cops::actor::{AnyEnv, Env, EnvConfig, make_env};
use cops::protocol::transport::iceoryx::{BatchHeader, IceoryxActor};
use cops::protocol::transport::{
    ActorTransport, BatchShape, SlotBatchMut, TransportError, Weights, WorkReply,
};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Fault {
    ProtocolVersion,
    SpecHash,
    Lengths,
    ActionOutOfRange,
    NanReward,
    StalePolicy,
    BehaviourProbability,
}

const EACH_ONCE: [Fault; 7] = [
    Fault::ProtocolVersion,
    Fault::SpecHash,
    Fault::Lengths,
    Fault::ActionOutOfRange,
    Fault::NanReward,
    Fault::StalePolicy,
    Fault::BehaviourProbability,
];

enum Plan {
    /// These faults, one per batch, in order.
    Sequence(VecDeque<Fault>),
    /// A NaN reward in every batch of slot 0.
    NanSlot0,
    Honest,
}

/// The built-in transport with faults injected into outgoing batches.
struct Faulty {
    inner: IceoryxActor,
    plan: Plan,
    /// (iteration, slot) pairs damaged so far: a sequence puts each fault on another one, so
    /// that a slot sent again after its rejection goes through. (Keyed by slot alone, the
    /// seventh fault waited for a slot number this actor had not had yet, which under load
    /// could take longer than the run.)
    damaged: HashSet<(u64, u32)>,
}

fn reborrow<'b>(b: &'b mut SlotBatchMut<'_>) -> SlotBatchMut<'b> {
    SlotBatchMut {
        inputs: b.inputs,
        actions: b.actions,
        rewards: b.rewards,
        terminated: b.terminated,
        truncated: b.truncated,
        behaviour_probs: b.behaviour_probs,
        episode_starts: b.episode_starts,
        observations: b.observations,
        visible: b.visible,
    }
}

impl ActorTransport for Faulty {
    fn request_work(&mut self, timeout: Duration) -> Result<Option<WorkReply>, TransportError> {
        self.inner.request_work(timeout)
    }

    fn wait_for_work(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.inner.wait_for_work(timeout)
    }

    fn weights(
        &mut self,
        policy_version: u64,
        timeout: Duration,
    ) -> Result<Option<Weights>, TransportError> {
        self.inner.weights(policy_version, timeout)
    }

    fn send_batch_with(
        &mut self,
        shape: BatchShape,
        fill: &mut dyn FnMut(SlotBatchMut<'_>),
    ) -> Result<(), TransportError> {
        let fault = match &mut self.plan {
            Plan::Sequence(faults)
                if self.damaged.insert((shape.meta.iteration, shape.meta.slot)) =>
            {
                faults.pop_front()
            }
            Plan::Sequence(_) => None,
            Plan::NanSlot0 => (shape.meta.slot == 0).then_some(Fault::NanReward),
            Plan::Honest => None,
        };
        let Some(fault) = fault else {
            return self.inner.send_batch_with(shape, fill);
        };
        eprintln!(
            "faulty actor: {fault:?} in iteration {} slot {}",
            shape.meta.iteration, shape.meta.slot
        );
        let n_actions = shape.n_actions as u32;
        let mut damage_content = |mut b: SlotBatchMut<'_>| {
            fill(reborrow(&mut b));
            match fault {
                Fault::ActionOutOfRange => b.actions[0] = n_actions,
                Fault::NanReward => b.rewards[0] = f32::NAN,
                Fault::BehaviourProbability => b.behaviour_probs[0] *= 0.5,
                _ => {}
            }
        };
        let mut damage_header = |h: &mut BatchHeader| match fault {
            Fault::ProtocolVersion => h.protocol_version += 1,
            Fault::SpecHash => h.spec_hash ^= 1,
            Fault::StalePolicy => h.policy_version = h.policy_version.wrapping_sub(1),
            // More steps than the payload holds: every array reads as empty.
            Fault::Lengths => h.n_steps += 1 << 30,
            _ => {}
        };
        self.inner
            .send_batch_edited(shape, &mut damage_content, &mut damage_header)
    }
}

fn arg(args: &[String], flag: &str) -> Result<String, String> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .cloned()
        .ok_or_else(|| format!("missing {flag}"))
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let run_id = arg(&args, "--run-id")?;
    let actor_id: u32 = arg(&args, "--actor-id")?
        .parse()
        .map_err(|_| "--actor-id: expected a number".to_string())?;
    let config_path = arg(&args, "--config")?;
    let text = std::fs::read_to_string(&config_path).map_err(|e| format!("{config_path}: {e}"))?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| e.to_string())?;
    let env_section = table
        .remove("env")
        .ok_or_else(|| format!("{config_path}: no [env] section"))?;
    let env_config: EnvConfig = env_section.try_into().map_err(|e| format!("[env]: {e}"))?;
    let env = make_env(&env_config).map_err(|e| e.to_string())?;

    let faulty = std::env::var("COPS_FAULTY_ACTORS").map_or(true, |ids| {
        ids.split(',').any(|id| id.trim().parse() == Ok(actor_id))
    });
    let plan = match std::env::var("COPS_FAULTS").as_deref() {
        _ if !faulty => Plan::Honest,
        Ok("each-once") => Plan::Sequence(EACH_ONCE.into_iter().collect()),
        Ok("nan-slot-0") => Plan::NanSlot0,
        Ok(other) => return Err(format!("COPS_FAULTS: unknown plan `{other}`")),
        Err(_) => Plan::Honest,
    };
    let options = ServeOptions::default();
    cops::protocol::cli::stop_on_signals();
    let served = serve_faulty(env, &run_id, actor_id, plan, &options);
    cops::protocol::transport::iceoryx::leave_run(&run_id);
    served
}

fn serve_faulty(
    env: AnyEnv,
    run_id: &str,
    actor_id: u32,
    plan: Plan,
    options: &ServeOptions,
) -> Result<(), String> {
    let (inner, network) =
        connect(env.spec(), run_id, actor_id, options).map_err(|e| e.to_string())?;
    let mut transport = Faulty {
        inner,
        plan,
        damaged: HashSet::new(),
    };
    let mut sampler = SlotSampler::new(env, network);
    let report = run_actor(
        &mut transport,
        &mut sampler,
        actor_id,
        ActorTimeouts::default(),
    )
    .map_err(|e| e.to_string())?;
    eprintln!("faulty actor {actor_id}: {report:?}");
    Ok(())
}

fn main() -> ExitCode {
    cops::protocol::transport::iceoryx::quiet_logs();
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
