//! Latest-command handoff from the 30 Hz side to the 1 kHz side: a fixed-capacity SPSC queue
//! (heapless), so neither side locks or allocates. The consumer drains it each tick and keeps
//! the newest entry; at 30 Hz in, 1 kHz out, it never fills unless the 1 kHz side has died,
//! which the producer then sees as an error.

use hal::Twist;
use heapless::spsc::{Consumer, Producer, Queue};

/// A target twist for the end-effector (base frame) and when the controller issued it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedTwist {
    pub base_twist: Twist,
    pub issued_s: f64,
}

/// Queue storage: 7 slots (heapless keeps one free).
pub type Mailbox = Queue<TimedTwist, 8>;

/// The 30 Hz end.
pub struct Sender<'a>(pub Producer<'a, TimedTwist>);

/// The 1 kHz end.
pub struct Receiver<'a>(pub Consumer<'a, TimedTwist>);

impl Sender<'_> {
    /// Publish a target. Fails when the queue is full: the command path is not consuming.
    pub fn send(&mut self, cmd: TimedTwist) -> Result<(), TimedTwist> {
        self.0.enqueue(cmd)
    }
}

impl Receiver<'_> {
    /// The newest target published since the last call, if any.
    pub fn latest(&mut self) -> Option<TimedTwist> {
        let mut newest = None;
        while let Some(c) = self.0.dequeue() {
            newest = Some(c);
        }
        newest
    }
}

/// Split a mailbox into its two ends.
pub fn split(mailbox: &mut Mailbox) -> (Sender<'_>, Receiver<'_>) {
    let (p, c) = mailbox.split();
    (Sender(p), Receiver(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn receiver_keeps_the_newest_and_a_dead_consumer_is_reported() {
        let mut mb = Mailbox::new();
        let (mut tx, mut rx) = split(&mut mb);
        assert_eq!(rx.latest(), None);
        for k in 0..3 {
            tx.send(TimedTwist {
                base_twist: Twist::ZERO,
                issued_s: k as f64,
            })
            .unwrap();
        }
        assert_eq!(rx.latest().unwrap().issued_s, 2.0);
        assert_eq!(rx.latest(), None);
        let mut full = 0;
        for k in 0..10 {
            if tx
                .send(TimedTwist {
                    base_twist: Twist::ZERO,
                    issued_s: k as f64,
                })
                .is_err()
            {
                full += 1;
            }
        }
        assert_eq!(full, 3, "7 slots, 10 sends");
    }
}
