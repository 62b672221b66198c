"""Material memex (thesis chapter 6): automatic material assignment and ranked suggestions."""
