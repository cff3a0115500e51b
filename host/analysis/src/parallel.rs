//! The one threading helper of the crate's compute stages (depth -> thermal mapping, normal
//! estimation): scoped threads over disjoint parts, with the caller's thread doing one part.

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
