"""shoreside."""
