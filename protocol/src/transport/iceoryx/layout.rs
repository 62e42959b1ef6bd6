//! A batch's word layout: its nine arrays at 8-byte aligned offsets, written in place by
//! the actor and read in place by the learner.

use super::*;

/// Word layout of a batch of `shape`: each array starts on an 8-byte boundary.
pub(super) fn layout(shape: &BatchShape) -> ([u64; BATCH_ARRAYS], usize) {
    let words = |bytes: usize| bytes.div_ceil(8);
    let n = shape.n_steps;
    let sizes = [
        words(n * shape.input_dim * 4),
        words(n * 4),
        words(n * 4),
        words(n),
        words(n),
        words(n * 4),
        words(shape.n_episodes * 4),
        words(n * 4),
        words(n * 4),
    ];
    let mut offsets = [0u64; BATCH_ARRAYS];
    let mut at = 0;
    for (o, s) in offsets.iter_mut().zip(sizes) {
        *o = at as u64;
        at += s;
    }
    (offsets, at.max(1))
}

/// Splits the words of a batch into its arrays, mutably.
pub(super) fn arrays_mut<'a>(words: &'a mut [u64], header: &BatchHeader) -> SlotBatchMut<'a> {
    let n = header.n_steps as usize;
    let d = header.input_dim as usize;
    let e = header.n_episodes as usize;
    let o = header.offsets.map(|x| x as usize);
    let (head, visible) = words.split_at_mut(o[Array::Visible as usize]);
    let (head, observations) = head.split_at_mut(o[Array::Observations as usize]);
    let (head, episode) = head.split_at_mut(o[Array::EpisodeStarts as usize]);
    let (head, probs) = head.split_at_mut(o[Array::BehaviourProbs as usize]);
    let (head, truncated) = head.split_at_mut(o[Array::Truncated as usize]);
    let (head, terminated) = head.split_at_mut(o[Array::Terminated as usize]);
    let (head, rewards) = head.split_at_mut(o[Array::Rewards as usize]);
    let (inputs, actions) = head.split_at_mut(o[Array::Actions as usize]);
    SlotBatchMut {
        inputs: &mut bytemuck::cast_slice_mut::<u64, f32>(inputs)[..n * d],
        actions: &mut bytemuck::cast_slice_mut::<u64, u32>(actions)[..n],
        rewards: &mut bytemuck::cast_slice_mut::<u64, f32>(rewards)[..n],
        terminated: &mut bytemuck::cast_slice_mut::<u64, u8>(terminated)[..n],
        truncated: &mut bytemuck::cast_slice_mut::<u64, u8>(truncated)[..n],
        behaviour_probs: &mut bytemuck::cast_slice_mut::<u64, f32>(probs)[..n],
        episode_starts: &mut bytemuck::cast_slice_mut::<u64, u32>(episode)[..e],
        observations: &mut bytemuck::cast_slice_mut::<u64, u32>(observations)[..n],
        visible: &mut bytemuck::cast_slice_mut::<u64, u32>(visible)[..n],
    }
}

/// A received batch, read in place from shared memory.
pub struct IceoryxBatch {
    pub(super) sample: Sample<ipc::Service, [u64], BatchHeader>,
    pub(super) expected_spec_hash: u64,
}

impl IceoryxBatch {
    pub fn header(&self) -> &BatchHeader {
        self.sample.user_header()
    }
}

/// `words[start..]` reinterpreted, `len` elements, or empty when the header lies.
pub(super) fn region<T: bytemuck::Pod>(words: &[u64], start: u64, len: u64) -> &[T] {
    let Some(tail) = words.get(start as usize..) else {
        return &[];
    };
    let all: &[T] = bytemuck::cast_slice(tail);
    all.get(..len as usize).unwrap_or(&[])
}

impl ReceivedBatch for IceoryxBatch {
    fn header_error(&self) -> Option<String> {
        let h = self.sample.user_header();
        if h.protocol_version != PROTOCOL_VERSION {
            return Some(format!(
                "protocol version {} (this learner speaks {PROTOCOL_VERSION})",
                h.protocol_version
            ));
        }
        if h.spec_hash != self.expected_spec_hash {
            return Some(format!(
                "spec hash {:#x} (the run's is {:#x})",
                h.spec_hash, self.expected_spec_hash
            ));
        }
        None
    }

    fn view(&self) -> SlotBatchView<'_> {
        batch_view(self.sample.user_header(), self.sample.payload())
    }
}

/// The arrays of a batch with header `h` in its payload words `w`, read in place.
pub fn batch_view<'a>(h: &BatchHeader, w: &'a [u64]) -> SlotBatchView<'a> {
    let n = h.n_steps;
    let o = h.offsets;
    // A header that does not fit its payload yields short arrays, which validation
    // refuses with a "lengths" error: nothing out of bounds is ever read.
    SlotBatchView {
        meta: BatchMeta {
            actor_id: h.actor_id,
            policy_version: h.policy_version,
            iteration: h.iteration,
            slot: h.slot,
        },
        input_dim: h.input_dim as usize,
        n_actions: h.n_actions as usize,
        inputs: region(
            w,
            o[Array::Inputs as usize],
            n.saturating_mul(u64::from(h.input_dim)),
        ),
        actions: region(w, o[Array::Actions as usize], n),
        rewards: region(w, o[Array::Rewards as usize], n),
        terminated: region(w, o[Array::Terminated as usize], n),
        truncated: region(w, o[Array::Truncated as usize], n),
        behaviour_probs: region(w, o[Array::BehaviourProbs as usize], n),
        episode_starts: region(w, o[Array::EpisodeStarts as usize], h.n_episodes),
        observations: region(w, o[Array::Observations as usize], n),
        visible: region(w, o[Array::Visible as usize], n),
    }
}
