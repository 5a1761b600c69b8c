"""AdamW with a step-decayed learning rate for stage 2, without ``torch.optim``.

``StepAdamW(params, lr, lr_step, lr_decay)`` does, step for step, what ``torch.optim.AdamW(params, lr,
weight_decay=0.01, foreach=True)`` followed by ``torch.optim.lr_scheduler.StepLR(opt, lr_step, lr_decay)`` does
(the same foreach ops in the same order on the same numbers: equal parameters after every step, tested). Why not
those two: the first ``torch.optim`` step in a process imports ``torch._dynamo``, 1.5-2 s on a 2-core CPU, which
the first grasp of every ``cadgrasp predict`` call paid (one call's stage 2 is about 1 s).
"""

import torch


class StepAdamW:
    """Decoupled-weight-decay Adam over ``params`` (leaf tensors with gradients), learning rate multiplied by
    ``lr_decay`` after every ``lr_step`` steps. ``step()`` reads each parameter's ``.grad`` and clears it."""

    def __init__(
        self,
        params: list[torch.Tensor],
        lr: float,
        lr_step: int,
        lr_decay: float,
        weight_decay: float = 0.01,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        self.lr, self.lr_step, self.lr_decay = float(lr), int(lr_step), float(lr_decay)
        self.weight_decay, self.betas, self.eps = float(weight_decay), betas, float(eps)
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.steps = 0

    @torch.no_grad()
    def step(self) -> None:
        params = self.params
        if any(p.grad is None for p in params):
            raise RuntimeError("StepAdamW.step: every parameter needs a gradient (call backward first)")
        grads = [p.grad for p in params]
        beta1, beta2 = self.betas
        self.steps += 1
        n = len(params)
        # the order and form of torch.optim.adam._multi_tensor_adam (decoupled decay, no amsgrad, float lr)
        torch._foreach_mul_(params, 1 - self.lr * self.weight_decay)
        torch._foreach_lerp_(self.exp_avg, grads, 1 - beta1)
        torch._foreach_mul_(self.exp_avg_sq, beta2)
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, 1 - beta2)
        step = float(self.steps)  # torch keeps the count in a float32 tensor and reads it back with .item()
        bias1, bias2 = 1 - beta1**step, 1 - beta2**step
        denom = torch._foreach_sqrt(self.exp_avg_sq)
        torch._foreach_div_(denom, [bias2**0.5] * n)
        torch._foreach_add_(denom, self.eps)
        torch._foreach_addcdiv_(params, self.exp_avg, denom, [(self.lr / bias1) * -1] * n)
        for p in params:
            p.grad = None
        if self.steps % self.lr_step == 0:  # StepLR: the rate it sets for the next step
            self.lr *= self.lr_decay
