"""Master side: PSPM-modulated haptic coupling (Sec. 4, eq. 28), devices and the operator."""
