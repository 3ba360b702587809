//! One small least-recently-used cache for the decoded images and feature maps that
//! matching and refinement reuse.
//!
//! Entries are weighed in units the caller chooses (1 per image, or bytes); when the
//! total exceeds the budget, the least recently used entries go, but the newest entry
//! always stays, so a single item larger than the budget is still cached. A linear
//! list is enough: the caches hold tens to a few hundred entries.
use std::collections::VecDeque;

/// A least-recently-used cache with a weight budget.
#[derive(Debug, Clone)]
pub struct Lru<K, V> {
    /// Least recently used first.
    entries: VecDeque<(K, V, usize)>,
    budget: usize,
    used: usize,
}

impl<K: PartialEq, V: Clone> Lru<K, V> {
    /// A cache of at most `capacity` entries (each weighs 1).
    pub fn with_capacity(capacity: usize) -> Self {
        Self::with_budget(capacity)
    }

    /// A cache whose entries weigh at most `budget` in all (the newest always kept).
    pub fn with_budget(budget: usize) -> Self {
        Lru {
            entries: VecDeque::new(),
            budget,
            used: 0,
        }
    }

    /// Number of entries held.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Total weight held.
    pub fn weight(&self) -> usize {
        self.used
    }

    /// The value for `key`, marked most recently used.
    pub fn get(&mut self, key: &K) -> Option<V> {
        let pos = self.entries.iter().position(|(k, _, _)| k == key)?;
        let entry = self.entries.remove(pos)?;
        let value = entry.1.clone();
        self.entries.push_back(entry);
        Some(value)
    }

    /// Holds `value` for `key` (replacing an older value), then drops least recently
    /// used entries while over the budget, never the one just inserted.
    pub fn insert(&mut self, key: K, value: V, weight: usize) {
        if let Some(pos) = self.entries.iter().position(|(k, _, _)| *k == key) {
            if let Some((_, _, w)) = self.entries.remove(pos) {
                self.used -= w;
            }
        }
        self.entries.push_back((key, value, weight));
        self.used += weight;
        while self.used > self.budget && self.entries.len() > 1 {
            if let Some((_, _, w)) = self.entries.pop_front() {
                self.used -= w;
            }
        }
    }

    /// The value for `key`, else `make()`'s, inserted with weight `weight(&value)`.
    pub fn get_or_try_insert<E>(
        &mut self,
        key: K,
        weight: impl FnOnce(&V) -> usize,
        make: impl FnOnce() -> Result<V, E>,
    ) -> Result<V, E> {
        if let Some(v) = self.get(&key) {
            return Ok(v);
        }
        let value = make()?;
        let w = weight(&value);
        self.insert(key, value.clone(), w);
        Ok(value)
    }
}

#[cfg(test)]
mod tests {
    use super::Lru;

    #[test]
    fn drops_the_least_recently_used_entry_first() {
        let mut c = Lru::with_capacity(2);
        c.insert(1, "a", 1);
        c.insert(2, "b", 1);
        assert_eq!(c.get(&1), Some("a")); // 2 is now the oldest
        c.insert(3, "c", 1);
        assert_eq!(c.get(&2), None);
        assert_eq!(c.get(&1), Some("a"));
        assert_eq!(c.get(&3), Some("c"));
        assert_eq!(c.len(), 2);
    }

    #[test]
    fn keeps_the_newest_entry_even_over_budget() {
        let mut c = Lru::with_budget(10);
        c.insert("small", 1, 4);
        c.insert("big", 2, 25);
        assert_eq!(c.len(), 1);
        assert_eq!(c.weight(), 25);
        assert_eq!(c.get(&"big"), Some(2));
    }

    #[test]
    fn replacing_a_key_reweighs_it() {
        let mut c = Lru::with_budget(10);
        c.insert(1, 'x', 6);
        c.insert(1, 'y', 3);
        assert_eq!(c.weight(), 3);
        assert_eq!(c.get(&1), Some('y'));
    }

    #[test]
    fn get_or_try_insert_makes_once_and_passes_errors() {
        let mut c: Lru<u8, u32> = Lru::with_capacity(4);
        let mut made = 0;
        for _ in 0..3 {
            let v: Result<u32, ()> = c.get_or_try_insert(
                7,
                |_| 1,
                || {
                    made += 1;
                    Ok(42)
                },
            );
            assert_eq!(v, Ok(42));
        }
        assert_eq!(made, 1);
        let e: Result<u32, &str> = c.get_or_try_insert(8, |_| 1, || Err("bad"));
        assert_eq!(e, Err("bad"));
        assert_eq!(c.len(), 1);
    }
}
