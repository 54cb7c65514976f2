//! What the senders' sequence numbers say about the link: frames lost (missing numbers) and
//! frames out of order (numbers going back), per sender.

/// The last sequence number of each sender, to count what the link lost.
#[derive(Debug, Clone, Default)]
pub struct Sequences {
    senders: Vec<SenderSequence>,
}

#[derive(Debug, Clone, Copy)]
struct SenderSequence {
    system_id: u32,
    component_id: u8,
    last: u8,
}

/// What a frame's sequence number says.
pub enum Sequence {
    /// In order, after this many missing frames.
    Next {
        lost: u8,
    },
    OutOfOrder,
}

impl Sequences {
    /// A bounded table: a flood of forged sender ids cannot grow it.
    const MAX_SENDERS: usize = 64;

    pub fn track(&mut self, system_id: u32, component_id: u8, seq: u8) -> Sequence {
        let known = self.senders.len();
        let sender = self
            .senders
            .iter_mut()
            .find(|s| s.system_id == system_id && s.component_id == component_id);
        match sender {
            Some(s) => {
                let ahead = seq.wrapping_sub(s.last.wrapping_add(1));
                if ahead < 128 {
                    s.last = seq;
                    Sequence::Next { lost: ahead }
                } else {
                    Sequence::OutOfOrder
                }
            }
            None => {
                if known < Self::MAX_SENDERS {
                    self.senders.push(SenderSequence {
                        system_id,
                        component_id,
                        last: seq,
                    });
                }
                Sequence::Next { lost: 0 }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_numbers_are_lost_and_a_step_back_is_out_of_order() {
        let mut s = Sequences::default();
        let mut lost = 0;
        let mut late = 0;
        for seq in [250u8, 251, 255, 0, 3, 2] {
            match s.track(1, 1, seq) {
                Sequence::Next { lost: n } => lost += n as u64,
                Sequence::OutOfOrder => late += 1,
            }
        }
        assert_eq!((lost, late), (5, 1));
        // Another sender has its own numbers.
        assert!(matches!(s.track(2, 1, 9), Sequence::Next { lost: 0 }));
    }
}
