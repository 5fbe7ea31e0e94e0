"""The limits on what one request makes: output frames, samples, sampling steps, seeds, jobs, stitch context, preview
frames. The CLI's arguments, the server, the request checks and the API read them here (files have their own
limits, in fileio.py)."""

MAX_OUTPUT_FRAMES = 10_000   # frames of one generated motion (in-betweening, at the model's rate)
MAX_SAMPLES = 100            # --samples
MAX_GENERATED_FRAMES = 50_000  # samples x output frames of one request (time: about a minute on a laptop CPU)
MAX_RENDER_FRAMES = 3_000    # frames of a GIF / MP4 preview (each ~0.3 MB of pixels while encoding)
MAX_STEPS = 10_000           # sampling steps of one request
MAX_SEED = 2**63 - 1
MAX_JOBS = 1000              # jobs of one `kinetween inbetween --jobs` list
MAX_CONTEXT = 1000           # --context of stitch
