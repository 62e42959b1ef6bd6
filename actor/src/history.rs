//! A fixed-capacity history of the last `H` observations, newest first.
//!
//! The policy inputs of FVRS-noise, RockSample and Pocman (docs/environments.md Sections 2.1, 3.9
//! and 4.1) are stacks of the last `H` observation rows, newest first, zero where no
//! observation has been made yet. The ring never allocates after construction.

/// The last `capacity` items pushed, readable newest first.
#[derive(Clone, Debug)]
pub struct History<T> {
    items: Vec<T>,
    // Index of the newest item; meaningful only when `len > 0`.
    newest: usize,
    len: usize,
}

impl<T: Copy + Default> History<T> {
    /// A history of `capacity` rows; `capacity` must be at least 1.
    pub fn new(capacity: usize) -> Self {
        assert!(capacity > 0, "a history needs at least one row");
        Self {
            items: vec![T::default(); capacity],
            newest: 0,
            len: 0,
        }
    }

    pub fn capacity(&self) -> usize {
        self.items.len()
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds `item` as the newest row, forgetting the oldest when full.
    #[inline]
    pub fn push(&mut self, item: T) {
        let cap = self.items.len();
        self.newest = if self.len == 0 {
            0
        } else {
            (self.newest + 1) % cap
        };
        self.items[self.newest] = item;
        self.len = (self.len + 1).min(cap);
    }

    /// The stored rows, newest first.
    #[inline]
    pub fn newest_first(&self) -> impl Iterator<Item = T> + '_ {
        let cap = self.items.len();
        (0..self.len).map(move |age| self.items[(self.newest + cap - age) % cap])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_keeps_the_last_rows_newest_first() {
        let mut h = History::<u32>::new(3);
        assert_eq!(h.newest_first().count(), 0);
        h.push(1);
        h.push(2);
        assert_eq!(h.newest_first().collect::<Vec<_>>(), [2, 1]);
        h.push(3);
        h.push(4);
        assert_eq!(h.newest_first().collect::<Vec<_>>(), [4, 3, 2]);
        h.clear();
        h.push(9);
        assert_eq!(h.newest_first().collect::<Vec<_>>(), [9]);
    }
}
