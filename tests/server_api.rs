//! The explanation server's API through tower `oneshot` (no socket): routes, shapes, errors.
