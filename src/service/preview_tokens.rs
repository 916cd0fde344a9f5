//! The previews kept for refinement (issue 21). A preview's answer carries
//! a token; the same clicks sent back with it go on from that fit
//! ([`crate::preview::refine`]) instead of starting again from rest. They
//! are kept in this process's memory, the oldest dropped first, so a token
//! that this process does not hold (another API process's, or one dropped)
//! gets a preview from rest: a token is a hint, never an error.

use crate::annotations::AnnotatedImage;
use crate::preview::PreviewFit;
use std::collections::hash_map::RandomState;
use std::collections::{HashMap, VecDeque};
use std::hash::{BuildHasher, Hasher};
use std::sync::Mutex;

/// Previews kept at most: each holds its surface and the solver's state
/// (about 1 MB for a 32k-vertex template on the preview's 200 tets).
pub const KEPT_PREVIEWS: usize = 32;

/// One kept preview and what it is the fit of.
#[derive(Debug, Clone)]
pub struct KeptPreview {
    pub template_id: i64,
    pub prior_id: Option<i64>,
    pub image: AnnotatedImage,
    pub fit: PreviewFit,
}

#[derive(Debug)]
pub struct PreviewTokens {
    /// Keyed at random per process: tokens are not guessed from each
    /// other, nor shared by two processes.
    keys: RandomState,
    inner: Mutex<Kept>,
}

#[derive(Debug, Default)]
struct Kept {
    issued: u64,
    previews: HashMap<String, KeptPreview>,
    /// Tokens, oldest first.
    order: VecDeque<String>,
}

impl Default for PreviewTokens {
    fn default() -> Self {
        PreviewTokens {
            keys: RandomState::new(),
            inner: Mutex::default(),
        }
    }
}

impl PreviewTokens {
    /// Takes the preview kept under `token` out (so that two requests never
    /// refine it at once).
    pub fn take(&self, token: &str) -> Option<KeptPreview> {
        let mut kept = self.inner.lock().ok()?;
        let preview = kept.previews.remove(token)?;
        kept.order.retain(|t| t != token);
        Some(preview)
    }

    /// Keeps `preview` under `token`, or under a new token when `None`, and
    /// drops the oldest beyond [`KEPT_PREVIEWS`]; the token.
    pub fn keep(&self, token: Option<String>, preview: KeptPreview) -> String {
        let Ok(mut kept) = self.inner.lock() else {
            return token.unwrap_or_default();
        };
        let token = token.unwrap_or_else(|| {
            kept.issued += 1;
            let half = |k: u64| {
                let mut h = self.keys.build_hasher();
                h.write_u64(kept.issued);
                h.write_u64(k);
                h.finish()
            };
            format!("{:016x}{:016x}", half(0), half(1))
        });
        if kept.previews.insert(token.clone(), preview).is_none() {
            kept.order.push_back(token.clone());
        }
        while kept.order.len() > KEPT_PREVIEWS {
            if let Some(oldest) = kept.order.pop_front() {
                kept.previews.remove(&oldest);
            }
        }
        token
    }
}
