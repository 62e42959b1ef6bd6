//! Who is alive in a run, and removing a run's files once the last process has left.

use super::*;

/// How often a process looks at which nodes of its run are alive: the learner to re-queue
/// the slots of an actor that died, an actor to notice that its learner is gone.
pub const CENSUS_INTERVAL: Duration = Duration::from_millis(250);

/// The names of the run's live nodes (`learner`, `actor_N`), or `None` if iceoryx2 could
/// not list them. Dead nodes' resources are removed on the way: a dead subscriber would
/// otherwise hold its publishers' memory (pitfall P1).
pub fn live_nodes(node: &Node<ipc::Service>) -> Option<Vec<String>> {
    let mut names = Vec::new();
    let mut dead = false;
    Node::<ipc::Service>::list(node.config(), |state| {
        match &state {
            NodeState::Alive(view) => {
                if let Some(details) = view.details() {
                    names.push(details.name().as_str().to_string());
                }
            }
            NodeState::Dead(_) => dead = true,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .ok()?;
    if dead {
        node.try_cleanup_dead_nodes();
    }
    Some(names)
}

/// The names of run `run_id`'s live nodes on this host (its shared memory), listed without
/// joining the run; empty when none is alive or the run was never here.
pub fn live_nodes_of(run_id: &str) -> Vec<String> {
    let Ok(config) = run_config(run_id) else {
        return Vec::new();
    };
    let mut names = Vec::new();
    let _ = Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = &state
            && let Some(details) = view.details()
        {
            names.push(details.name().as_str().to_string());
        }
        CallbackProgression::Continue
    });
    names
}

/// Call after this process dropped its end of run `run_id`: when no process of the run is
/// left alive, removes every file of the run (iceoryx2 keeps a per-prefix management file by
/// design, and dead nodes leave theirs). The last process out cleans up; returns how many
/// files went.
pub fn leave_run(run_id: &str) -> usize {
    let Ok(config) = run_config(run_id) else {
        return 0;
    };
    let mut alive = false;
    let listed = Node::<ipc::Service>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive = true;
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    if listed.is_err() || alive {
        return 0;
    }
    remove_run_files(run_id)
}

/// Every file of run `run_id` in `/dev/shm` and `/tmp/iceoryx2` (at any depth).
pub fn run_files(run_id: &str) -> Vec<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, prefix, found);
            } else if entry.file_name().to_string_lossy().starts_with(prefix) {
                found.push(path);
            }
        }
    }
    let prefix = format!("cops_{run_id}_");
    let mut found = Vec::new();
    walk(std::path::Path::new("/dev/shm"), &prefix, &mut found);
    walk(std::path::Path::new("/tmp/iceoryx2"), &prefix, &mut found);
    found
}

/// Removes every file run `run_id` left in `/dev/shm` and `/tmp/iceoryx2` (iceoryx2 keeps a
/// per-prefix management file by design), once no process of the run is alive. Returns how
/// many files went.
pub fn remove_run_files(run_id: &str) -> usize {
    fn sweep(dir: &std::path::Path, prefix: &str, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name();
            if path.is_dir() {
                sweep(&path, prefix, removed);
                // A node's directory holds only its own files; drop it once empty.
                let _ = std::fs::remove_dir(&path);
            } else if name.to_string_lossy().starts_with(prefix)
                && std::fs::remove_file(&path).is_ok()
            {
                *removed += 1;
            }
        }
    }
    let prefix = format!("cops_{run_id}_");
    let mut removed = 0;
    sweep(std::path::Path::new("/dev/shm"), &prefix, &mut removed);
    sweep(std::path::Path::new("/tmp/iceoryx2"), &prefix, &mut removed);
    removed
}
