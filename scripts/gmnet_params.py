"""Parameter counts of GMNet (seed 001 §4.1.4) against Table 5.1, from the reference modules.

The network is written out here after Jinfu0913/GMNet `toolbox/models/GMNet.py` (Zhou et al.
2021, IEEE TIP), with the module names of its `state_dict`, on torchvision's ResNet-18/34
(BasicBlock restated: torchvision is not needed otherwise) and with seed 001's changes: a
one-channel thermal `encoder_thermal_conv1`, one semantic logit (C = 1), one binary logit
(BCE with logits instead of the 2-class CE). The reference builds several modules its forward
never calls (tp1, tp2, tpmid, convb, ss1, ss2, decoder1, con1, projectlayer, classify); they
are left out. With ResNet-18/34 the fusion widths follow the encoder: densefuse1/2/3 take
128/256/512 channels, tp3/4/5 map 128/256/512 → 64, lfe2 takes layer1's 64.

The forward runs once on a 64×96 input to check the graph; then the count of every reading of
the heads is printed next to Table 5.1:

* all three heads (the reference's semantic, binary and boundary outputs; boundary 2 logits);
* the three heads less the binary head proper (`md`, `classfier2`), the binary attention
  (`decoder2_withoutup`, `lfe2`) kept: one reading of GMNet18-1L ("binary loss omitted");
* semantic + binary (the boundary branch `lfe1`, `fd`, `classfier3` removed: seed Fig. 4.6);
* semantic only (every module that feeds only the binary or boundary output removed).

Run: python scripts/gmnet_params.py  (needs torch).
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

TABLE = {18: {"GMNet18": 31.98, "GMNet18-1L": 31.87}, 34: {"GMNet34": 52.20}}


class BasicBlock(nn.Module):
    """torchvision.models.resnet.BasicBlock."""

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + identity)


def resnet_layer(inplanes, planes, blocks, stride):
    downsample = None
    if stride != 1 or inplanes != planes:
        downsample = nn.Sequential(
            nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes)
        )
    layers = [BasicBlock(inplanes, planes, stride, downsample)]
    layers += [BasicBlock(planes, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


def up2(x):
    """nn.Upsample(scale_factor=2, mode='bilinear', align_corners=True)."""
    return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


class BasicConv2d(nn.Module):
    """conv + BN (the reference defines a ReLU but never applies it)."""

    def __init__(self, cin, cout, kernel_size, padding=0, dilation=1):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel_size, 1, padding, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return self.bn(self.conv(x))


class BBasicConv2d(nn.Module):
    """conv + BN + ReLU as `basicconv.0/1/2`."""

    def __init__(self, cin, cout, kernel_size, padding=0):
        super().__init__()
        self.basicconv = nn.Sequential(
            nn.Conv2d(cin, cout, kernel_size, 1, padding, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    def forward(self, x):
        return self.basicconv(x)


class DenseLayer(nn.Module):
    def __init__(self, in_c, out_c, down_factor, k=4):
        super().__init__()
        mid = out_c // down_factor
        self.down = nn.Conv2d(in_c, mid, 1)
        self.denseblock = nn.ModuleList(
            [BBasicConv2d(mid * i, mid, 3, 1) for i in range(1, k + 1)]
        )
        self.fuse = BBasicConv2d(in_c + mid, out_c, 3, 1)

    def forward(self, x):
        down = self.down(x)
        outs = []
        for block in self.denseblock:
            feats = block(torch.cat((*outs, down), dim=1))
            outs.append(feats)
        return self.fuse(torch.cat((x, feats), dim=1))


class DenseFuseLayer(nn.Module):
    def __init__(self, in_c, out_c):
        super().__init__()
        self.fuse_down_mul = BBasicConv2d(in_c, in_c, 3, 1)
        self.res_main = DenseLayer(in_c, in_c, in_c // out_c)
        self.fuse_main = BBasicConv2d(in_c, out_c, 3, 1)

    def forward(self, a, b):
        feat = self.fuse_down_mul(a + b)
        return self.fuse_main(self.res_main(feat) + feat)


class Fuseblock(nn.Module):
    """The deep fusion of one level (DFFM's dense part): rgb + t and rgb · t into DenseFuse."""

    def __init__(self, c, out=64):
        super().__init__()
        self.dense = DenseFuseLayer(c, out)

    def forward(self, rgb, t):
        return self.dense(rgb + t, rgb * t)


class DilationConvB(nn.Module):
    def __init__(self, cin, cout, k, d):
        super().__init__()
        self.cov = nn.Sequential(
            BasicConv2d(cin, cout, (1, k), padding=(0, (k - 1) // 2)),
            BasicConv2d(cout, cout, (k, 1), padding=((k - 1) // 2, 0)),
            BasicConv2d(cout, cout, 3, padding=d, dilation=d),
        )

    def forward(self, x):
        return self.cov(x)


class CMC(nn.Module):
    def __init__(self, c=64, k=3):
        super().__init__()
        mid = c // 4
        self.down = nn.Conv2d(c, mid, 1)
        self.denseblock = nn.ModuleList(
            [DilationConvB(mid * i, mid, 2 * i + 1, 2 * i + 1) for i in range(1, k + 1)]
        )
        self.fuse = BBasicConv2d(c + mid, c, 3, 1)

    def forward(self, x):
        down = self.down(x)
        outs = []
        for block in self.denseblock:
            feats = block(torch.cat((*outs, down), dim=1))
            outs.append(feats)
        return self.fuse(torch.cat((x, feats), dim=1))


class DecoderWithout(nn.Module):
    """`decoder_without`: three (conv + BN) + BN + ReLU blocks and a residual."""

    def __init__(self, c=64):
        super().__init__()
        for i in (1, 2, 3):
            block = nn.Sequential(BasicConv2d(c, c, 3, 1), nn.BatchNorm2d(c), nn.ReLU(True))
            setattr(self, f"block{i}", block)

    def forward(self, x):
        return self.block3(self.block2(self.block1(x))) + x


class Decoder(DecoderWithout):
    """`decoder`: `decoder_without` then ×2 bilinear (align_corners=True)."""

    def forward(self, x):
        return up2(super().forward(x))


class ChannelAttention(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.fc1 = nn.Conv2d(c, c // 16, 1, bias=False)
        self.fc2 = nn.Conv2d(c // 16, c, 1, bias=False)

    def forward(self, x):
        m = F.adaptive_max_pool2d(x, 1)
        return x * torch.sigmoid(self.fc2(F.relu(self.fc1(m))))


class LFE(nn.Module):
    """The shallow fusion of one level (SFFM)."""

    def __init__(self, c, out=64):
        super().__init__()
        self.conv1 = nn.Conv2d(1, 1, 7, padding=3, bias=False)
        self.tp = nn.Conv2d(c, out, 1)
        self.ca = ChannelAttention(out)

    def forward(self, x1, x2):
        m = self.conv1(torch.max(x2, dim=1, keepdim=True)[0])
        out = x1 * torch.sigmoid(m + x1) + m
        return self.ca(self.tp(out))


class GMNet(nn.Module):
    """`widths` = ResNet layer1..layer4 widths and the fusion width (the reference: 64 on
    torchvision's 64, 128, 256, 512); tests/gmnet.rs uses small ones."""

    def __init__(self, depth=18, heads=("semantic", "attention", "binary"),
                 widths=(64, 128, 256, 512, 64)):
        super().__init__()
        blocks = {18: [2, 2, 2, 2], 34: [3, 4, 6, 3]}[depth]
        self.heads = heads
        w0, w1, w2, w3, f = widths
        for side, cin in (("thermal", 1), ("rgb", 3)):
            setattr(self, f"encoder_{side}_conv1", nn.Conv2d(cin, w0, 7, 2, 3, bias=False))
            setattr(self, f"encoder_{side}_bn1", nn.BatchNorm2d(w0))
            for i, (cin_l, cout, st) in enumerate(
                [(w0, w0, 1), (w0, w1, 2), (w1, w2, 2), (w2, w3, 2)]
            ):
                layer = resnet_layer(cin_l, cout, blocks[i], st)
                setattr(self, f"encoder_{side}_layer{i + 1}", layer)
        self.tp3 = nn.Conv2d(w1, f, 1)
        self.tp4 = nn.Conv2d(w2, f, 1)
        self.tp5 = nn.Conv2d(w3, f, 1)
        self.densefuse1 = Fuseblock(w1, f)
        self.densefuse2 = Fuseblock(w2, f)
        self.densefuse3 = Fuseblock(w3, f)
        for name in ("in1", "in2", "in3", "gc1", "gc2", "gc3"):
            setattr(self, name, CMC(f))
        self.decoder5 = Decoder(f)
        self.decoder4 = Decoder(f)
        self.decoder3 = Decoder(f)
        self.decoder2 = Decoder(f)
        self.classfier1 = nn.Sequential(nn.Conv2d(f, 1, 1, bias=False))
        if "attention" in heads:
            self.decoder2_withoutup = DecoderWithout(f)
            self.lfe2 = LFE(w0, f)
        if "binary" in heads:
            self.md = DecoderWithout(f)
            self.classfier2 = nn.Sequential(nn.Conv2d(f, 1, 1, bias=False))
        if "boundary" in heads:
            self.lfe1 = LFE(w0, f)
            self.fd = DecoderWithout(f)
            self.classfier3 = nn.Sequential(nn.Conv2d(f, 2, 1, bias=False))

    def encoder(self, side, x):
        x = F.relu(getattr(self, f"encoder_{side}_bn1")(getattr(self, f"encoder_{side}_conv1")(x)))
        feats = [x]
        x = F.max_pool2d(x, 3, 2, 1)
        for i in range(1, 5):
            x = getattr(self, f"encoder_{side}_layer{i}")(x)
            feats.append(x)
        return feats

    def forward(self, rgb, thermal):
        r, r1, r2, r3, r4 = self.encoder("rgb", rgb)
        t, t1, t2, t3, t4 = self.encoder("thermal", thermal)
        gc3 = self.gc3(self.in3(self.densefuse3(r4, t4)) + self.tp5(r4))
        gc2 = self.gc2(self.in2(self.densefuse2(r3, t3)) + self.tp4(r3))
        df1 = self.densefuse1(r2, t2)
        gc1 = self.gc1(self.in1(df1) + self.tp3(r2))
        de3 = self.decoder3(gc1 + self.decoder4(gc2 + self.decoder5(gc3)))
        out1 = self.decoder2(de3)
        outs = [up2(self.classfier1(out1))]
        if "binary" in self.heads:
            ss2 = self.lfe2(r1, t1) + up2(df1)
            out2 = self.md(up2(ss2 * self.decoder2_withoutup(de3)))
            outs.append(up2(self.classfier2(out2)))
        if "boundary" in self.heads:
            out3 = self.fd(self.lfe1(r, t) * out1)
            outs.append(up2(self.classfier3(out3)))
        return outs


def count(m):
    return sum(p.numel() for p in m.parameters())


def main():
    readings = [
        ("all three heads", ("semantic", "attention", "binary", "boundary")),
        ("three heads less md, classfier2", ("semantic", "attention", "boundary")),
        ("semantic + binary (Fig. 4.6)", ("semantic", "attention", "binary")),
        ("semantic only", ("semantic",)),
    ]
    for depth in (18, 34):
        table = ", ".join(f"{k} {v:.2f} M" for k, v in TABLE[depth].items())
        print(f"ResNet-{depth} (Table 5.1: {table})")
        for what, heads in readings:
            net = GMNet(depth, heads).eval()
            with torch.no_grad():
                outs = net(torch.rand(1, 3, 64, 96), torch.rand(1, 1, 64, 96))
            shapes = [tuple(o.shape) for o in outs]
            print(f"  {what:33s} {count(net):>11,d}  outputs {shapes}")


if __name__ == "__main__":
    main()
