"""Advisory policies: PCP, residual policies and the OSL constant advice."""
