//! COCO AP against reference numbers produced by pycocotools 2.0 (`COCOeval`, iouType
//! "bbox") on a random case with two categories, crowd regions, tiny boxes, score ties and
//! false positives. The reference was produced by a Python script building the same JSON,
//! running `evaluate(); accumulate(); summarize()` and dumping `stats` (once with the
//! default area ranges, once with `params.areaRng` set to the thesis' ranges).

use fusionseg::metrics::coco::{detections_from_json, CocoGroundTruth};
use fusionseg::metrics::{evaluate_bbox, AreaRanges};
use std::path::Path;

const GT: &str = r#"{"images": [{"id": 1, "width": 200, "height": 200, "file_name": "0.png"}, {"id": 2, "width": 200, "height": 200, "file_name": "1.png"}, {"id": 3, "width": 200, "height": 200, "file_name": "2.png"}, {"id": 4, "width": 200, "height": 200, "file_name": "3.png"}, {"id": 5, "width": 200, "height": 200, "file_name": "4.png"}, {"id": 6, "width": 200, "height": 200, "file_name": "5.png"}], "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [121.78032312209152, 12.679911836933186, 5.375784799430781, 6.498816185261733], "area": 27.17362209802169, "iscrowd": 1}, {"id": 2, "image_id": 2, "category_id": 1, "bbox": [7.459015583168857, 91.29164756687737, 83.51010394728345, 79.59904262069718], "area": 6208.753452340674, "iscrowd": 0}, {"id": 3, "image_id": 5, "category_id": 1, "bbox": [51.804554618264284, 9.580779477955677, 73.78959219365609, 136.45238827066015], "area": 9684.442364172372, "iscrowd": 0}, {"id": 4, "image_id": 5, "category_id": 1, "bbox": [109.42478474786866, 182.89809101533496, 1.353365722761516, 1.6036501168991992], "area": 2.1693542775311645, "iscrowd": 0}, {"id": 5, "image_id": 5, "category_id": 1, "bbox": [7.332514056856782, 157.8281970861839, 27.20934245934683, 18.123979820271295], "area": 477.85314554148084, "iscrowd": 0}, {"id": 6, "image_id": 6, "category_id": 2, "bbox": [41.91326016283421, 51.36354423768764, 23.623831068618653, 29.406225042882767], "area": 549.4270660826567, "iscrowd": 0}, {"id": 7, "image_id": 6, "category_id": 2, "bbox": [91.43712408572986, 131.36538907592097, 3.88838645101307, 6.611237323252589], "area": 20.14602871153529, "iscrowd": 0}, {"id": 8, "image_id": 6, "category_id": 2, "bbox": [19.111793407122104, 15.018265347000515, 92.27999433990661, 118.92801097156281], "area": 8551.919554471677, "iscrowd": 0}, {"id": 9, "image_id": 6, "category_id": 1, "bbox": [61.1401205346625, 128.97717147688954, 13.475743518148017, 9.786030095007074], "area": 96.34090451318247, "iscrowd": 0}], "categories": [{"id": 1, "name": "a"}, {"id": 2, "name": "b"}]}"#;
const DT: &str = r#"[{"image_id": 1, "category_id": 2, "bbox": [59.57018655434414, 129.15331626379836, 49.78659694001268, 24.042911868599948], "score": 0.23}, {"image_id": 2, "category_id": 1, "bbox": [-9.022569471963077, 94.14157132388407, 95.53794847044782, 68.1341111944169], "score": 0.92}, {"image_id": 2, "category_id": 1, "bbox": [131.82999905070625, 14.618146459631582, 36.67817267957724, 29.26857356568002], "score": 0.14}, {"image_id": 2, "category_id": 2, "bbox": [116.84588785467477, 128.28383702899464, 11.63236012042373, 48.30852680601195], "score": 0.42}, {"image_id": 2, "category_id": 2, "bbox": [87.63776894552984, 135.63026562716627, 41.84037887981122, 29.127114029188558], "score": 0.68}, {"image_id": 3, "category_id": 1, "bbox": [104.7923805497261, 48.95854327600406, 49.558492598571945, 33.89240356596339], "score": 0.54}, {"image_id": 3, "category_id": 1, "bbox": [94.94638573185495, 148.210805177911, 29.025824553417173, 6.099714673884464], "score": 0.27}, {"image_id": 5, "category_id": 1, "bbox": [109.5323087433294, 182.90298076750773, 0.818288408543047, 1.482003580143153], "score": 0.97}, {"image_id": 5, "category_id": 1, "bbox": [1.9186480553261545, 163.1242150653292, 21.523676661964046, 23.061323420508486], "score": 0.68}, {"image_id": 6, "category_id": 2, "bbox": [45.787674203780476, 51.64294423532271, 22.962317622724058, 29.04274320985681], "score": 0.62}, {"image_id": 6, "category_id": 2, "bbox": [91.75220931292839, 131.40959116407097, 2.8511191876370283, 4.5428108248031975], "score": 0.25}, {"image_id": 6, "category_id": 2, "bbox": [43.00325228871021, 33.51955813517568, 116.91232570198805, 114.449257308165], "score": 0.13}, {"image_id": 6, "category_id": 1, "bbox": [63.7020017531787, 128.12959597907906, 13.99971121925627, 13.023156307694004], "score": 0.96}]"#;
const PYCOCOTOOLS_COCO: [f64; 12] = [
    0.10437293729372936,
    0.46782178217821785,
    0.0,
    0.1927392739273927,
    0.19999999999999998,
    0.0,
    0.15333333333333332,
    0.17,
    0.17,
    0.2,
    0.2,
    0.0,
];
const PYCOCOTOOLS_THESIS: [f64; 12] = [
    0.0948019801980198,
    0.4183168316831683,
    0.0,
    0.09999999999999999,
    0.09999999999999999,
    0.13044554455445545,
    0.14583333333333331,
    0.16249999999999998,
    0.16249999999999998,
    0.1,
    0.1,
    0.19166666666666665,
];

#[test]
fn stats_match_pycocotools() {
    let gt = CocoGroundTruth::from_json(GT, Path::new("gt.json")).unwrap();
    let dt = detections_from_json(DT, Path::new("dt.json"), &gt).unwrap();
    for (ranges, expected) in [
        (AreaRanges::Coco, PYCOCOTOOLS_COCO),
        (AreaRanges::Thesis, PYCOCOTOOLS_THESIS),
    ] {
        let s = evaluate_bbox(&gt, &dt, ranges);
        for (i, (a, b)) in s.stats.iter().zip(expected).enumerate() {
            assert!(
                (a - b).abs() < 1e-12,
                "{ranges:?} stat {i}: {a} vs pycocotools {b}"
            );
        }
    }
}
