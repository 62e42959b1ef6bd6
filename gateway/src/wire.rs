//! How the run's messages cross hosts: a fixed-size message as its `#[repr(C)]` bytes; a
//! message with a payload (weights, a batch, the run description) as its header's bytes
//! followed by the payload's bytes as they are in shared memory, so a batch keeps the word
//! layout the learner reads in place. Nothing is re-encoded; both hosts must share the byte
//! order, which [`BYTE_ORDER_MARK`] checks when a host joins.
//!
//! Everything that arrives is checked for its length before it is used; what is malformed
//! is an `Err` naming the message, never a panic.

use bytemuck::Pod;
use protocol::transport::iceoryx::{BatchHeader, DescriptionHeader, WeightsHeader};

/// Written by a joining host in its native byte order: the serving host reads it back as
/// this value only when the two orders agree.
pub const BYTE_ORDER_MARK: u32 = 0x0102_0304;

/// The bytes of a fixed-size message.
pub fn bytes_of<T: Pod>(message: &T) -> &[u8] {
    bytemuck::bytes_of(message)
}

/// A fixed-size message from exactly its bytes.
pub fn message<T: Pod>(bytes: &[u8], what: &str) -> Result<T, String> {
    bytemuck::try_pod_read_unaligned(bytes).map_err(|_| {
        format!(
            "{what}: {} bytes, expected {}",
            bytes.len(),
            std::mem::size_of::<T>()
        )
    })
}

/// A header followed by its payload, as one buffer.
pub fn with_payload<H: Pod>(header: &H, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(std::mem::size_of::<H>() + payload.len());
    out.extend_from_slice(bytemuck::bytes_of(header));
    out.extend_from_slice(payload);
    out
}

/// Splits a buffer into its header and payload bytes; the payload must be whole `T`s.
pub fn split<H: Pod, T: Pod>(bytes: &[u8], what: &str) -> Result<(H, usize), String> {
    let n = std::mem::size_of::<H>();
    if bytes.len() < n {
        return Err(format!(
            "{what}: {} bytes, shorter than its {n}-byte header",
            bytes.len()
        ));
    }
    let header = bytemuck::pod_read_unaligned(&bytes[..n]);
    let rest = bytes.len() - n;
    let size = std::mem::size_of::<T>();
    if !rest.is_multiple_of(size) {
        return Err(format!(
            "{what}: a payload of {rest} bytes is not a whole number of {size}-byte elements"
        ));
    }
    Ok((header, rest / size))
}

/// A weights message's header and its number of floats, checked against each other.
pub fn weights(bytes: &[u8]) -> Result<(WeightsHeader, usize), String> {
    let (h, n) = split::<WeightsHeader, f32>(bytes, "weights message")?;
    let expected = h.n_params.checked_mul(u64::from(h.n_candidates.max(1)));
    if expected != Some(n as u64) {
        return Err(format!(
            "weights message: header says {} parameters x {} candidates, payload holds {n} values",
            h.n_params, h.n_candidates
        ));
    }
    Ok((h, n))
}

/// A batch's header and its number of words (the learner checks the arrays themselves).
pub fn batch(bytes: &[u8]) -> Result<(BatchHeader, usize), String> {
    split::<BatchHeader, u64>(bytes, "batch")
}

/// The run description's header and its text's length.
pub fn description(bytes: &[u8]) -> Result<(DescriptionHeader, usize), String> {
    split::<DescriptionHeader, u8>(bytes, "run description")
}

/// The payload bytes of a buffer whose header is an `H`.
pub fn payload_of<H: Pod>(bytes: &[u8]) -> &[u8] {
    &bytes[std::mem::size_of::<H>().min(bytes.len())..]
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::transport::iceoryx::{PROTOCOL_VERSION, WorkAnswerMessage};

    #[test]
    fn a_message_survives_its_bytes_and_a_wrong_length_is_refused() {
        let answer = WorkAnswerMessage {
            protocol_version: PROTOCOL_VERSION,
            actor_id: 7,
            slot: 3,
            seed: 0xdead_beef,
            ..WorkAnswerMessage::default()
        };
        let bytes = bytes_of(&answer).to_vec();
        assert_eq!(message::<WorkAnswerMessage>(&bytes, "answer"), Ok(answer));
        let err = message::<WorkAnswerMessage>(&bytes[1..], "answer").unwrap_err();
        assert!(err.contains("71 bytes, expected 72"), "{err}");
    }

    #[test]
    fn weights_and_batches_keep_their_payload_bit_for_bit() {
        let params = [1.5f32, -0.0, f32::MIN_POSITIVE, 3.0];
        let header = WeightsHeader {
            protocol_version: PROTOCOL_VERSION,
            n_candidates: 2,
            n_params: 2,
            ..WeightsHeader::default()
        };
        let bytes = with_payload(&header, bytemuck::cast_slice(&params));
        let (h, n) = weights(&bytes).unwrap();
        assert_eq!((h, n), (header, 4));
        let back: Vec<f32> = payload_of::<WeightsHeader>(&bytes)
            .chunks(4)
            .map(|b| f32::from_ne_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            params.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        // A header that disagrees with its payload, a torn payload, a short buffer.
        let lying = with_payload(
            &WeightsHeader {
                n_params: 3,
                ..header
            },
            bytemuck::cast_slice(&params),
        );
        assert!(weights(&lying).unwrap_err().contains("payload holds 4"));
        assert!(batch(&[0u8; 10]).unwrap_err().contains("shorter than"));
        let torn = with_payload(&BatchHeader::default(), &[0u8; 12]);
        assert!(batch(&torn).unwrap_err().contains("not a whole number"));
    }

    proptest::proptest! {
        /// Whatever arrives from another host, every parser answers Ok or Err, never panics,
        /// and an Ok is consistent with the bytes it was given.
        #[test]
        fn any_bytes_are_parsed_or_refused(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            if let Ok((h, n)) = weights(&bytes) {
                proptest::prop_assert_eq!(n * 4 + std::mem::size_of::<WeightsHeader>(), bytes.len());
                proptest::prop_assert_eq!(h.n_params * u64::from(h.n_candidates.max(1)), n as u64);
            }
            if let Ok((_, n)) = batch(&bytes) {
                proptest::prop_assert_eq!(n * 8 + std::mem::size_of::<BatchHeader>(), bytes.len());
            }
            let _ = description(&bytes);
            let _ = message::<WorkAnswerMessage>(&bytes, "answer");
            let _ = message::<protocol::transport::iceoryx::SpecMessage>(&bytes, "spec");
            let _ = payload_of::<BatchHeader>(&bytes);
        }
    }
}
