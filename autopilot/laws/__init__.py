"""Second-order sliding-mode control laws of Levant et al. (2000), section II."""
