"""The drive-level derivation: decoupling, discretisation, reduction, verification, the paper audit and the exported design."""
