# rewardpipe label: a person labels the pairs of a query table in the browser; answers go to a JSON-lines file.
# rewardpipe label dataset_root=data/preference_sets/seed0 queries=runs/adapt/drawer-open-v3/disagreement-K25-none-seed0/queries_adapt.safetensors
# then: rewardpipe adapt (same dataset_root, task, init, method, num_queries, seed) labels=<that folder>/answers.jsonl
defaults:
  - label_schema          # types and ranges (pipeline/config/)
  - _self_

queries: null             # (required) a QueryTable (.safetensors) of one task, e.g. the queries_adapt.safetensors of `rewardpipe adapt`
dataset_root: data/preference_sets/seed0   # the preference set whose episodes the table names
split: valid              # the set's split of those episodes: train, valid (adapt's queries) or valid_prior
answers: null             # the answers file (JSON lines, appended); null: answers.jsonl next to the queries file
session: null             # the answers' session name; null: the queries file's name without .safetensors
side_seed: 0              # segment 0 shown left or right by a coin from (side_seed, session), against side bias; null: always left
host: 127.0.0.1           # address to serve on (127.0.0.1: this machine only)
port: 8765                # port to serve on (0: any free port)
width: 240                # clip frame width in pixels
height: 240               # clip frame height in pixels
camera: corner            # MuJoCo camera of the clips: corner, corner2, corner3, corner4, topview, behindGripper, gripperPOV
frame_stride: 2           # render every n-th step of a segment (1: all 25; rendering is ~3-7 frames/s at 240x240 on one CPU core)
fps: 10                   # playback frames per second on the page
render_ahead: 3           # queries rendered ahead of the person
tolerance: 1.0e-4         # largest |replayed - stored observation| accepted for a clip; more is an error
exit_when_done: true      # stop serving once every query is answered (false: serve until Ctrl-C)

hydra:
  job:
    name: label
  run:
    dir: runs/label/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
