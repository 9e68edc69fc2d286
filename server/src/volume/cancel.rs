//! A cancel flag for the long loops of reading and resampling (an upload job's cancel and its
//! time limit). Readers check it per chunk of bytes read or skipped and per page; resampling
//! per reference z-slice and per modality. A check is one atomic load, so it costs nothing
//! next to the work of a chunk.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::{Result, VolumeError};

/// Shared with whoever may cancel; [`Cancel::never`] (the default) is never cancelled.
#[derive(Clone, Debug, Default)]
pub struct Cancel {
    flag: Option<Arc<AtomicBool>>,
}

impl Cancel {
    /// A flag nobody sets: the command line, the data directory's volumes.
    pub fn never() -> Cancel {
        Cancel::default()
    }

    /// Cancelled once `flag` is true.
    pub fn new(flag: Arc<AtomicBool>) -> Cancel {
        Cancel { flag: Some(flag) }
    }

    pub fn is_cancelled(&self) -> bool {
        self.flag.as_ref().is_some_and(|f| f.load(Ordering::Relaxed))
    }

    /// `Err(VolumeError::Cancelled)` once cancelled, for `?` inside a loop.
    pub fn check(&self) -> Result<()> {
        if self.is_cancelled() { Err(VolumeError::Cancelled) } else { Ok(()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cancel_flag() {
        assert!(Cancel::never().check().is_ok());
        let flag = Arc::new(AtomicBool::new(false));
        let c = Cancel::new(flag.clone());
        assert!(c.check().is_ok());
        flag.store(true, Ordering::SeqCst);
        assert!(matches!(c.clone().check(), Err(VolumeError::Cancelled)));
    }
}
