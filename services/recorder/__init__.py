"""The recorder: sessions to disk as MCAP, and the tools that read them back."""
