# Generates tests/data/distill/sklearn.json from tests/data/distill/embeddings.npy
# (scikit-learn 1.x in /work/venv). Run from the repository root:
#   /work/venv/bin/python tests/distill_golden.py
import json, numpy as np, sklearn
from sklearn.manifold import TSNE, trustworthiness
from sklearn.cluster import DBSCAN, KMeans, AffinityPropagation

X = np.load("tests/data/distill/embeddings.npy").astype(np.float64)
tsne = TSNE(n_components=2, perplexity=30.0, init="pca", random_state=0, method="barnes_hut", angle=0.5)
Y = tsne.fit_transform(X)
out = {
    "sklearn": sklearn.__version__,
    "tsne": {"perplexity": 30.0, "k": 5, "embedding": np.round(Y, 5).tolist()},
}
Y = np.array(out["tsne"]["embedding"])  # the rounded points are what the test reads
out["tsne"]["trustworthiness"] = float(trustworthiness(X, Y, n_neighbors=5))
out["dbscan"] = []
for eps, ms in [(0.5, 1), (1.0, 1), (1.5, 1), (2.1, 1), (1.0, 3), (2.1, 5)]:
    labels = DBSCAN(eps=eps, min_samples=ms).fit(Y).labels_
    out["dbscan"].append({"eps": eps, "min_samples": ms, "labels": labels.tolist()})
out["kmeans"] = []
for k in [3, 6, 12]:
    km = KMeans(n_clusters=k, n_init=10, random_state=0).fit(Y)
    out["kmeans"].append({"k": k, "inertia": float(km.inertia_)})
out["affinity"] = []
first = DBSCAN(eps=3.0, min_samples=1).fit(Y).labels_
biggest = np.bincount(first).argmax()
for name, idx in [("all", np.arange(len(Y))), ("largest_dbscan_cluster", np.flatnonzero(first == biggest))]:
    ap = AffinityPropagation(damping=0.65, random_state=0).fit(Y[idx])
    out["affinity"].append({"subset": name, "indices": idx.tolist(), "damping": 0.65,
                            "labels": ap.labels_.tolist(), "n_iter": int(ap.n_iter_)})
json.dump(out, open("tests/data/distill/sklearn.json", "w"))
print({k: (v if k != "tsne" else v["trustworthiness"]) for k, v in out.items() if k in ("tsne", "kmeans")})
