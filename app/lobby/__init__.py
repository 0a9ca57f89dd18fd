"""The lab's lobby: every rig's card, the TA overview, the recordings and their replays."""
