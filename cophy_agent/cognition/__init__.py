"""The cognitive side: text encoders, the prior store (token -> C), captions and intent commands."""
