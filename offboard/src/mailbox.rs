//! A one-slot mailbox between Zenoh's callback thread and a control loop: the newest item
//! replaces an unread one, so a loop that falls behind skips, never queues.

use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// Holds at most one item; [`Mailbox::put`] replaces, [`Mailbox::take_timeout`] waits.
#[derive(Debug, Default)]
pub struct Mailbox<T> {
    slot: Mutex<Option<T>>,
    ready: Condvar,
}

impl<T> Mailbox<T> {
    /// An empty mailbox.
    pub fn new() -> Self {
        Self {
            slot: Mutex::new(None),
            ready: Condvar::new(),
        }
    }

    /// Leaves `item`, dropping an unread one.
    pub fn put(&self, item: T) {
        *self.slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(item);
        self.ready.notify_one();
    }

    /// The item, waiting at most `timeout` for one.
    pub fn take_timeout(&self, timeout: Duration) -> Option<T> {
        let slot = self.slot.lock().unwrap_or_else(|p| p.into_inner());
        let (mut slot, _) = self
            .ready
            .wait_timeout_while(slot, timeout, |s| s.is_none())
            .unwrap_or_else(|p| p.into_inner());
        slot.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_item_replaces_an_unread_one() {
        let m = Mailbox::new();
        assert_eq!(m.take_timeout(Duration::from_millis(1)), None);
        m.put(1);
        m.put(2);
        assert_eq!(m.take_timeout(Duration::from_millis(1)), Some(2));
        assert_eq!(m.take_timeout(Duration::from_millis(1)), None);
    }

    #[test]
    fn a_waiting_reader_wakes_on_put() {
        let m = std::sync::Arc::new(Mailbox::new());
        let writer = {
            let m = m.clone();
            std::thread::spawn(move || m.put(7))
        };
        assert_eq!(m.take_timeout(Duration::from_secs(10)), Some(7));
        writer.join().unwrap();
    }
}
