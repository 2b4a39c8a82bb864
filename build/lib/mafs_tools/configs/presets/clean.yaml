# The clean preset: the frames render the map crop exactly (the Disagreement defaults).
{}
