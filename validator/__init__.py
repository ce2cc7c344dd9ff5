"""lopoly validator: renders exported assets headlessly and judges them against the hi-poly reference."""
