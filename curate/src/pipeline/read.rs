//! Reading recordings on several threads while the caller judges them in input order, with
//! the read-ahead bounded in bytes.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::sync::{mpsc, Condvar, Mutex};

use collab_ingest::{IngestError, Recording};

/// What the reader hands the caller.
pub(super) enum Delivery {
    /// Recording `index` has been read (completion order: for progress).
    Read { index: usize, bytes: u64 },
    /// Recording `index`, in input order: every earlier one has been delivered.
    Ready {
        index: usize,
        result: Result<Recording, IngestError>,
    },
}

struct State {
    next: usize,
    /// File bytes of recordings taken but not yet handed over as `Ready` and returned.
    held: u64,
    outstanding: usize,
    stop: bool,
}

/// Reads recordings `0..sizes.len()` (`read(i)`; `sizes[i]` its size on disk) on `threads`
/// threads and calls `f` on the main thread: `Read` as each file finishes, `Ready` in input
/// order. A thread takes the next file only while the files taken
/// and not yet handed over (read, or being read) total at most `read_ahead` bytes on disk, or
/// when nothing is held at all: a slow file never lets the others pile up without bound.
/// `f` returning `Break` stops the run: no further file is started, and the ones in flight are
/// dropped.
pub(super) fn read_in_order(
    sizes: &[u64],
    read: impl Fn(usize) -> Result<Recording, IngestError> + Sync,
    threads: usize,
    read_ahead: u64,
    mut f: impl FnMut(Delivery) -> ControlFlow<()>,
) {
    let n = sizes.len();
    if n == 0 {
        return;
    }
    let threads = threads.clamp(1, n);
    let state = Mutex::new(State {
        next: 0,
        held: 0,
        outstanding: 0,
        stop: false,
    });
    let wake = Condvar::new();
    let (tx, rx) = mpsc::channel::<(usize, Result<Recording, IngestError>)>();
    std::thread::scope(|s| {
        for _ in 0..threads {
            let (tx, state, wake, read) = (tx.clone(), &state, &wake, &read);
            s.spawn(move || loop {
                let i = {
                    let mut st = state.lock().unwrap();
                    loop {
                        if st.stop || st.next >= n {
                            return;
                        }
                        if st.outstanding == 0 || st.held + sizes[st.next] <= read_ahead {
                            break;
                        }
                        st = wake.wait(st).unwrap();
                    }
                    let i = st.next;
                    st.next += 1;
                    st.held += sizes[i];
                    st.outstanding += 1;
                    i
                };
                let result = read(i);
                if tx.send((i, result)).is_err() {
                    return;
                }
            });
        }
        drop(tx);
        let mut waiting = BTreeMap::new();
        let mut expect = 0;
        let mut stopped = false;
        for (i, result) in rx {
            if stopped {
                continue;
            }
            if f(Delivery::Read {
                index: i,
                bytes: sizes[i],
            })
            .is_break()
            {
                stopped = true;
            } else {
                waiting.insert(i, result);
                while let Some(result) = waiting.remove(&expect) {
                    let flow = f(Delivery::Ready {
                        index: expect,
                        result,
                    });
                    {
                        let mut st = state.lock().unwrap();
                        st.held -= sizes[expect];
                        st.outstanding -= 1;
                    }
                    expect += 1;
                    if flow.is_break() {
                        stopped = true;
                        break;
                    }
                    wake.notify_all();
                }
            }
            if stopped {
                waiting.clear();
                state.lock().unwrap().stop = true;
                wake.notify_all();
            }
        }
    });
}
