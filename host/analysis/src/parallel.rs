//! The one threading helper of the crate's compute stages (depth -> thermal mapping, normal
//! estimation, registration search): scoped threads over disjoint parts, with the caller's
//! thread doing one part, and an order-keeping map built on it.

/// Runs `work` on every item, all but the last on scoped threads of their own and the last
/// on the calling thread. False if a thread could not be started (the OS refused one); the
/// items that did run still ran completely.
pub(crate) fn run_parallel<T: Send>(items: Vec<T>, work: impl Fn(T) + Sync) -> bool {
    let work = &work;
    std::thread::scope(|s| {
        let mut items = items.into_iter();
        let last = items.next_back();
        let mut spawned = true;
        for item in items {
            spawned &= std::thread::Builder::new()
                .spawn_scoped(s, move || work(item))
                .is_ok();
        }
        if let Some(item) = last {
            work(item);
        }
        spawned
    })
}

/// `f` of every item, on up to `threads` scoped threads over contiguous chunks. The results
/// come back in item order and each is computed alone, so they do not depend on `threads`.
pub(crate) fn par_map<A: Sync, B: Send>(
    items: &[A],
    threads: usize,
    f: impl Fn(&A) -> B + Sync,
) -> Vec<B> {
    let threads = threads.clamp(1, items.len().max(1));
    if threads == 1 {
        return items.iter().map(&f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    let mut out: Vec<Option<B>> = items.iter().map(|_| None).collect();
    let parts: Vec<(&[A], &mut [Option<B>])> =
        items.chunks(chunk).zip(out.chunks_mut(chunk)).collect();
    run_parallel(parts, |(part, slots)| {
        for (x, slot) in part.iter().zip(slots) {
            *slot = Some(f(x));
        }
    });
    // Items whose thread could not be started are computed here.
    items
        .iter()
        .zip(out)
        .map(|(x, r)| r.unwrap_or_else(|| f(x)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn par_map_keeps_item_order_for_any_thread_count() {
        let items: Vec<u64> = (0..23).collect();
        let serial: Vec<u64> = items.iter().map(|x| x * x + 1).collect();
        for threads in [0, 1, 2, 3, 7, 64] {
            assert_eq!(par_map(&items, threads, |x| x * x + 1), serial, "{threads}");
        }
        assert!(par_map(&[] as &[u64], 4, |x| *x).is_empty());
    }
}
