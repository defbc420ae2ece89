"""``rca adapt``: learning on the vehicle (docs/adaptation.md)."""
