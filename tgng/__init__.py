"""Time-growing neural gas (Butz, Reif & Herbort 2008): learn, plan and act on a map."""
