//! Rendered tracking views (history, changes, trend.svg) kept by their ETag.
//!
//! The ETag of a view names the participant's version (raised by triggers whenever the
//! participant's data change) and the query, so an entry can never be stale: a change
//! makes a new tag, and the old entry is simply never asked for again and ages out.
//! Dashboards poll the same few views over and over; after the first request each poll
//! costs one indexed read of the version and a copy of the bytes. Bounded by total size,
//! oldest entry out first.

use axum::body::Bytes;
use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;

/// A bounded map from ETag to rendered body and its content type.
pub struct ViewCache {
    capacity_bytes: usize,
    inner: Mutex<Inner>,
}

#[derive(Default)]
struct Inner {
    entries: HashMap<String, (Bytes, &'static str)>,
    /// Tags in insertion order, oldest first.
    order: VecDeque<String>,
    bytes: usize,
}

impl ViewCache {
    /// A cache holding at most `capacity_bytes` of bodies (0 disables it).
    pub fn new(capacity_bytes: usize) -> ViewCache {
        ViewCache {
            capacity_bytes,
            inner: Mutex::new(Inner::default()),
        }
    }

    /// The body rendered under `tag`, if kept.
    pub fn get(&self, tag: &str) -> Option<(Bytes, &'static str)> {
        let inner = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        inner.entries.get(tag).cloned()
    }

    /// Keep `body` under `tag`, dropping the oldest entries to stay within capacity. A
    /// body larger than a quarter of the capacity is not kept.
    pub fn put(&self, tag: &str, body: Bytes, content_type: &'static str) {
        if body.len() > self.capacity_bytes / 4 {
            return;
        }
        let mut inner = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if inner.entries.contains_key(tag) {
            return;
        }
        while inner.bytes + body.len() > self.capacity_bytes {
            let Some(oldest) = inner.order.pop_front() else {
                break;
            };
            if let Some((old, _)) = inner.entries.remove(&oldest) {
                inner.bytes -= old.len();
            }
        }
        inner.bytes += body.len();
        inner.order.push_back(tag.to_string());
        inner.entries.insert(tag.to_string(), (body, content_type));
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_bodies_by_tag_within_its_capacity_oldest_out_first() {
        let cache = ViewCache::new(400);
        cache.put("a", Bytes::from(vec![0; 100]), "application/json");
        cache.put("b", Bytes::from(vec![1; 100]), "image/svg+xml");
        assert_eq!(cache.get("b").unwrap().1, "image/svg+xml");
        assert_eq!(cache.bytes(), 200);
        // Too big to keep: over a quarter of the capacity.
        cache.put("huge", Bytes::from(vec![2; 101]), "application/json");
        assert!(cache.get("huge").is_none());
        for tag in ["c", "d", "e"] {
            cache.put(tag, Bytes::from(vec![3; 100]), "application/json");
        }
        assert!(cache.get("a").is_none(), "the oldest went first");
        assert!(cache.get("b").is_some() && cache.get("e").is_some());
        assert_eq!(cache.bytes(), 400);
        // A second put under a kept tag changes nothing.
        cache.put("e", Bytes::from(vec![9; 10]), "application/json");
        assert_eq!(cache.get("e").unwrap().0.len(), 100);
    }
}
