# Recipe "paper" (train.recipe: paper): the LiBeamsNet paper's network and training, as published.
# Every key is required; params.yaml overrides any of them (a non-null value there wins).
model:
  conv_filters: 6            # 1-D convolution filters (one set, shared by the acc and gyro windows)
  kernel_size: 2             # convolution kernel length [IMU samples]
  conv_activation: tanh      # after the convolution: relu | tanh | gelu | elu
  hidden: [512, 256, 64]     # widths of the fully connected hidden layers
  activation: relu           # after each hidden layer: relu | tanh | gelu | elu
  dropout: 0.2               # dropout before the first fully connected layer
  normalize: false           # standardise IMU and beam inputs with training-split statistics
  init: kaiming_uniform      # weight init: kaiming_uniform (every layer) | torch (PyTorch's defaults)
  stats: false               # a branch of per-window IMU statistics (mean, std, sub-window means) into the MLP
  skip: false                # a linear path from the available beams (and the statistics) straight to the output
  fuse_beams: false          # the available beams also enter the first hidden layer (false: only the linear head)
  pool: 1                    # average-pool the convolution output over this many time steps (1: none)
  norm: none                 # none | layer: LayerNorm between each hidden layer and its activation
  stats_clip: 0.0            # > 0: the statistics clipped to their [q, 1 - q] training quantiles, then standardised
  stats_log: false           # the statistics' stds as log(std), all statistics standardised (needs stats)

train:
  epochs: 50                 # passes over the training split (early stopping may end sooner)
  batch_size: 32             # windows per optimizer step
  lr: 0.01                   # learning rate (the peak of a schedule)
  optimizer: rmsprop         # rmsprop | adam | adamw | sgd
  weight_decay: 0.0          # weight decay: decoupled (adamw) or an L2 term in the gradient (the others)
  scheduler: none            # learning-rate schedule per step: none | cosine | onecycle
  warmup_epochs: 0.0         # cosine: linear warm-up over this many epochs
  grad_clip: 0.0             # max gradient norm per network (0: off)
  patience: 0                # early stopping after this many epochs without a better val loss (0: off)
  skip_init: default         # default | ridge: the skip path starts as the ridge fit on train, the head at 0
  refit_skip: false          # after training, the skip path refitted on train + val (needs skip_init: ridge)
